# The registered comparison of issue #24: when to choose QtOpt, and when SAC.
# Committed before the first run of either phase; the sweep refuses to start without it, and refuses YAML entries
# of these levels changed since this commit (registrations/README.md). Audited before commit by an independent
# review of the rule, the settings and the compute plan; its fixes are in.
name: when_qtopt
description: >-
  QtOpt (CEM argmax over the critic, maxmin selection, with and without CAT) against SB3's SAC and TD3, every method
  with the paper's critic: two separate critic networks, each with its own NatureCNN and a [256, 256] head. Each
  method's exploration is tuned with the same budget on seeds disjoint from the evaluation seeds. Four levels whose
  one-step multimodal-state fraction grows from Excavation-v0 (2 %) to ExcavationOrder-v1 (47 %).
hypotheses:
  - id: H1
    statement: >-
      With equal critics and tuned exploration, SAC still beats QtOpt + maxmin + CAT on Excavation-v0 in final task
      progress. Three registered outcomes: "holds" (SAC ahead), "reversed" (QtOpt + maxmin + CAT ahead), "not shown"
      (neither; never read as equivalence).
  - id: H2
    statement: >-
      QtOpt's advantage over SAC in final task progress grows with the level's multimodal-state fraction, as an
      association across these four levels (not a causal claim: the levels also differ in pile and difficulty).
      H2a: QtOpt + maxmin + CAT; H2b: QtOpt + maxmin.
  - id: H3
    statement: With separate critic networks, CAT improves QtOpt + maxmin in final task progress.
  - id: H4
    statement: >-
      CAT reduces QtOpt + maxmin's overestimation (Fig. 11: the Q estimate of fixed initial states above the
      discounted return obtained from them).
methods:
  qtopt_maxmin_cat:
    algo: qtopt
    label: QtOpt + maxmin + CAT
    hyperparams:
      critic_regularizer: cat
      # stated in full (hyperparams/qtopt.yml has the same): epsilon is the L2 norm of the whole image's
      # perturbation, not rescaled to the 36x44 image (the earlier ablation qtopt_maxmin_cat_eps_scaled did not
      # change the verdict, docs/results.md)
      critic_regularizer_kwargs: {adversary: max_q, virtual_target: conservative, epsilon: 1.0, xi: 1.0e-6,
        epsilon_reference_shape: null}
      policy_kwargs: {net_arch: [256, 256], separate_critic_networks: true, action_selection: maxmin}
  qtopt_maxmin:
    algo: qtopt
    label: QtOpt + maxmin
    hyperparams:
      critic_regularizer: null
      critic_regularizer_kwargs: null
      policy_kwargs: {net_arch: [256, 256], separate_critic_networks: true, action_selection: maxmin}
  sac:
    algo: sac
    label: SAC
    hyperparams:
      policy: sb3_qtopt.baselines.SACCnnPolicy
      policy_kwargs: {net_arch: {pi: [256, 256], qf: [256, 256]}, separate_critic_networks: true}
  td3:
    algo: td3
    label: TD3
    levels: [Excavation-v0]
    hyperparams:
      policy: sb3_qtopt.baselines.TD3CnnPolicy
      policy_kwargs: {net_arch: {pi: [256, 256], qf: [256, 256]}, separate_critic_networks: true}
  sac_shared_cnn:
    algo: sac
    label: SAC with SB3's stock critic (one CNN shared by the twin critics)
    levels: [Excavation-v0]
    hyperparams:
      policy: CnnPolicy
      policy_kwargs: {net_arch: {pi: [256, 256], qf: [256, 256]}}
levels: [Excavation-v0, ExcavationTrench80cm-v0, ExcavationTrench100cm-v0, ExcavationOrder-v1]
seeds: [0, 1, 2, 3, 4]
run:
  description: 20k steps, 36x44 images, batch 64, learning_starts 500, 10 episodes every 2,500 steps, 100 final.
  n_timesteps: 20000
  eval_freq: 2500
  n_eval_episodes: 10
  n_q_states: 20
  final_n_eval_episodes: 100
  final_eval_seed: 3000000
  env_kwargs: {image_size: [36, 44]}
  hyperparams: {batch_size: 64, learning_starts: 500, buffer_size: 20000}
  num_threads: 1
  checkpoint_freq: 2500
metrics: [final_task_progress, final_success_rate, final_return, last_q_gap]
tuning:
  # one seed on each end of the ladder (2 runs per setting, the same for every method), so that the selected
  # exploration is not Excavation-v0's alone
  seeds: [100]
  levels: [Excavation-v0, ExcavationOrder-v1]
  # the tuning runs' final evaluation uses landscapes 5,000,000-5,000,099: selection never sees the test landscapes
  final_eval_seed: 5000000
  # the default first: ties go to the setting listed first. SAC: the initial entropy coefficient (its log is
  # learned at 3e-4 per step from 1.0, which takes most of a 20k-step run to fall to 0.05; the target entropy
  # stays 'auto', -3)
  settings:
    qtopt_maxmin_cat: [{exploration_fraction: 0.4}, {exploration_fraction: 0.1}, {exploration_fraction: 1.0}]
    qtopt_maxmin: [{exploration_fraction: 0.4}, {exploration_fraction: 0.1}, {exploration_fraction: 1.0}]
    sac: [{ent_coef: auto}, {ent_coef: auto_0.1}, {ent_coef: auto_0.01}]
    td3: [{noise_std: 0.1}, {noise_std: 0.05}, {noise_std: 0.2}]
    sac_shared_cnn: [{ent_coef: auto}, {ent_coef: auto_0.1}, {ent_coef: auto_0.01}]
  selection_rule: {metric: final_task_progress, aggregate: mean}
reading_rule: |
  Score of a run: final_task_progress x 100, the mean task progress in % of its 100 final-evaluation episodes on
  landscapes 3,000,000-3,000,099, after 20,000 steps. Five runs (seeds 0-4) per method and level. Statistics with
  rliable: IQM (rliable.metrics.aggregate_iqm) and probability of improvement P(X > Y)
  (rliable.metrics.probability_of_improvement), each with a percentile interval from rliable's stratified
  bootstrap over runs (10,000 resamples, numpy seed 0); where a statistic spans levels, the levels are rliable's
  tasks. The verdict on P(X > Y) at level c: "X ahead of Y" if the c interval's lower end is above 0.5, "Y ahead
  of X" if its upper end is below 0.5, otherwise "no difference shown" (never read as equivalence, whatever the
  means say). c = 95 % for H1-H4; 99.4 % (95 % Bonferroni-corrected over 8) for the 8 per-level verdicts of
  "which algorithm when". The report prints, from a simulation of the rule at 5 vs 5 runs, its false-positive
  rate and its power at a difference of one seed standard deviation.
  - H1 (Excavation-v0): P(SAC > QtOpt + maxmin + CAT): SAC ahead = "holds", QtOpt + maxmin + CAT ahead =
    "reversed", otherwise "not shown".
  - H2: per level l, D_l = IQM(QtOpt X) - IQM(SAC) in percentage points, and m_l the level's one-step
    multimodal-state fraction of benchmarks/results/levels.json (registered now: Excavation-v0 0.020,
    ExcavationTrench80cm-v0 0.150, ExcavationTrench100cm-v0 0.390, ExcavationOrder-v1 0.473). b = the
    least-squares slope of D_l on m_l over the 4 levels; its 95 % interval from 10,000 resamples that redraw the 5
    runs of every (level, method) cell with replacement, independently (numpy seed 0). "Supported" only if the
    interval's lower end is above 0 AND each of the 4 leave-one-level-out slopes (point estimates) is above 0 AND
    the slope against the value-measure fraction (0.10, 0.36, 0.26, 0.56; point estimate) is above 0.
    "Contradicted" only if the interval's upper end is below 0 and the same three checks hold with the sign
    reversed. Otherwise "not shown" ("not robust" where the interval alone would decide). The slope over the three
    trench levels only is reported beside it, with no verdict. H2a: X = QtOpt + maxmin + CAT; H2b: X = QtOpt +
    maxmin. Wording: an association across these four levels, never "because of multimodality".
  - H3: P(QtOpt + maxmin + CAT > QtOpt + maxmin) over the 4 levels as tasks: "CAT improves" if ahead, "CAT hurts"
    if behind, otherwise "no difference shown"; the per-level P values are reported, with no verdict of their own.
  - H4: score = last_q_gap (the Q estimate of the 20 fixed initial states minus the discounted return obtained
    from them, at the evaluation at 20,000 steps). P(gap of QtOpt + maxmin > gap of QtOpt + maxmin + CAT) over the
    4 levels as tasks. "CAT reduces the overestimation" if above 0.5 and the IQM gap of QtOpt + maxmin + CAT is >= 0
    on every level (below 0 on a level: "CAT turns overestimation into underestimation there"); "CAT increases it"
    if below 0.5; otherwise "no difference shown". The Q estimates and the returns are reported separately too.
  - Which algorithm when: for every level and each QtOpt variant, the verdict on P(QtOpt > SAC) at 99.4 %. The
    README and docs/results.md state these verdicts and the numbers (IQM with 95 % intervals, P with interval) and
    nothing beyond them; every other reading is marked exploratory.
  - Linking arms on Excavation-v0, reported with the same verdict rule at 95 %, not hypotheses: P(SAC > SAC with
    SB3's shared critic CNN) (what separate critics do for SAC, both tuned alike), and TD3's scores. Comparing the
    shared-CNN SAC arm with the earlier cpu_long SAC runs at 20,000 steps is exploratory only.
  - Success rate (final_success_rate x 100) is reported per level with intervals and read by the same P rule,
    unless on that level every run of every method is at 0 % (floored) or every run is at 100 % (saturated).
  - QtOpt's documented default becomes QtOpt + maxmin + CAT if H3 says "CAT improves", otherwise QtOpt + maxmin
    (the cheaper of the two, at 0.6x the CPU time per step); with the exploration_fraction its tuning selected.
  - Failed runs: a run that fails for the infrastructure (a killed worker, a stopped session, a machine) is rerun;
    a run that fails because of the method (a NaN or an exception in the algorithm's own code, reproduced on a
    rerun) scores the random policy's task progress of benchmarks/results/levels.json on that level, and the
    report lists it. All runs of the evaluation phase come from one code snapshot, the tuning phase's commit, and
    one CPU type (the sweep and the report refuse otherwise); if the sweep has to move to another CPU type, every
    run of the evaluation phase is rerun there.
  - If the compute runs out before all 70 runs: the sweep is seed-major, so it stops at the last seed complete for
    every method and level, and the report reads the k < 5 seeds by the same rules, saying k.
compute_plan: |
  Costs measured before any run (benchmarks/protocol_speed.py --whole-run, docs/speed.md, AMD EPYC, one torch
  thread, batch 64, 36x44): CPU seconds per environment step of the whole learn() loop, median [min, max]:
  QtOpt + maxmin + CAT 0.121 [0.103, 0.138], QtOpt + maxmin 0.072 [0.062, 0.084], SAC 0.065 [0.056, 0.076], TD3
  0.046 [0.038, 0.052], SAC with the shared CNN 0.052 [0.046, 0.056].
  Tuning: 5 methods x 3 settings x 2 (level, seed) = 30 runs of 20,000 steps: 6 x 0.356 s x 20,000 = 11.9
  core-hours. Evaluation: 5 seeds x (4 levels x (QtOpt + maxmin + CAT, QtOpt + maxmin, SAC) + Excavation-v0 x (TD3,
  SAC with the shared CNN)) = 70 runs: 5 x (4 x 0.258 + 0.098) s x 20,000 = 31.4 core-hours. Periodic and final
  evaluations about 1.2 core-hours. In all about 45 core-hours at the median costs, 51 at the high ends of the
  measured ranges: at the issue's budget of 50, so the stopping rule above applies if it runs over. The run length,
  20,000 steps (8 % of the paper's 250,000), is set by that budget: 37,500 steps would need 82 core-hours. The long
  protocol's curves (docs/results.md) put most methods near their 37,500-step task progress by 20,000 steps (SAC
  on Excavation-v0 at 0.81 against 0.90), so this is a comparison at a fixed, small budget and is reported as such.
  Machines: this project's 2-core VM, two workers with one torch thread each (scripts/registered_sweep.sh), about
  23 hours of wall-clock time with both cores busy, over several 3-hour sessions; every run checkpoints every
  2,500 steps and resumes exactly. The tuning phase runs first; its selection (python -m
  sb3_qtopt.experiments.registration select) is committed before the evaluation phase starts, which runs on the
  tuning phase's code commit.
