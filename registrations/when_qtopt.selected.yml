registration: when_qtopt
registration_commit: a47b1127ae3a611dc7b02f18568fc3d4f3193cc2
dataset: results/when_qtopt-tuning
rule:
  metric: final_task_progress
  aggregate: mean
selected:
  qtopt_maxmin_cat:
    setting: 1
    hyperparams:
      exploration_fraction: 0.1
    scores:
      0:
      - 0.7402768339385203
      - 0.6301165782148097
      1:
      - 0.7266009834037428
      - 0.7784001919760836
      2:
      - 0.5961461262051952
      - 0.4579152701814339
  qtopt_maxmin:
    setting: 1
    hyperparams:
      exploration_fraction: 0.1
    scores:
      0:
      - 0.6378493678597599
      - 0.677616107862055
      1:
      - 0.7845104898966707
      - 0.8111135580708481
      2:
      - 0.5953180409891174
      - 0.5044813760735556
  sac:
    setting: 1
    hyperparams:
      ent_coef: auto_0.1
    scores:
      0:
      - 0.87885682753294
      - 0.4829855047648401
      1:
      - 0.8999831893412231
      - 0.7797870443478971
      2:
      - 0.8877948615330663
      - 0.7238255838093339
  td3:
    setting: 2
    hyperparams:
      noise_std: 0.2
    scores:
      0:
      - 0.0398935007521002
      - 0.1497096370806507
      1:
      - 0.0398935007521002
      - 0.1497096370806507
      2:
      - 0.7833855999493105
      - 0.1613297517506296
  sac_shared_cnn:
    setting: 0
    hyperparams:
      ent_coef: auto
    scores:
      0:
      - 0.86186860590297
      - 0.7631135522407991
      1:
      - 0.8851517693077194
      - 0.6743049305517583
      2:
      - 0.8830397579774761
      - 0.7178051528467537
