import numpy as np
import pytest
import torch as th

from sb3_qtopt.common.cem import CEMSettings, cem_maximize


def bimodal(x: th.Tensor) -> th.Tensor:
    """Two narrow peaks on [-1, 1]: global max 1.0 at -0.6, local max 0.8 at +0.6."""
    x = x[..., 0]
    return th.exp(-((x + 0.6) ** 2) / 0.02) + 0.8 * th.exp(-((x - 0.6) ** 2) / 0.02)


LOW, HIGH = th.tensor([-1.0]), th.tensor([1.0])


def test_best_finds_global_max_of_bimodal_function():
    gen = th.Generator().manual_seed(0)
    res = cem_maximize(
        bimodal, LOW, HIGH, n_states=500, n_samples=64, n_elites=5, n_iterations=2, output="best", generator=gen
    )
    # the global maximum is 1.0 at -0.6; the other mode only reaches 0.8
    found_global = (res.actions[:, 0] + 0.6).abs() < 0.1
    assert found_global.float().mean() > 0.95
    assert res.scores.mean() > 0.97
    # returned scores are the scores of the returned actions
    th.testing.assert_close(res.scores, bimodal(res.actions.unsqueeze(1)).squeeze(1))


def test_mean_lands_between_modes_where_best_does_not():
    gen = th.Generator().manual_seed(0)
    best = cem_maximize(bimodal, LOW, HIGH, 500, 64, 5, 1, output="best", generator=gen)
    gen = th.Generator().manual_seed(0)
    mean = cem_maximize(bimodal, LOW, HIGH, 500, 64, 5, 1, output="mean", generator=gen)
    between_mean = (mean.actions[:, 0].abs() < 0.45).float().mean()
    between_best = (best.actions[:, 0].abs() < 0.45).float().mean()
    # the elites split between both modes for many states: their mean falls into the valley
    assert between_mean > 0.2
    assert between_best == 0.0
    assert mean.scores.mean() < best.scores.mean() - 0.1
    th.testing.assert_close(mean.scores, bimodal(mean.actions.unsqueeze(1)).squeeze(1))


def test_batched_independent_states_and_multidim():
    n_states, dim = 64, 3
    gen = th.Generator().manual_seed(1)
    centers = th.rand(n_states, dim, generator=gen) * 1.6 - 0.8

    def score(c: th.Tensor) -> th.Tensor:
        return -((c - centers.unsqueeze(1)) ** 2).sum(-1)

    res = cem_maximize(score, -th.ones(dim), th.ones(dim), n_states, 256, 10, 4, generator=gen)
    assert res.actions.shape == (n_states, dim) and res.scores.shape == (n_states,)
    # every state converges to its own centre; CEM occasionally collapses early on one state (max error up
    # to 0.27 over 1000 seeds), so the bounds are on the median and on the fraction of states: over 1000
    # seeds the median error stays below 0.004 and at least 96 % of the states are within 0.05
    error = (res.actions - centers).abs().amax(dim=1)
    assert error.median() < 0.02
    assert (error < 0.05).float().mean() >= 0.9


def test_samples_clipped_to_bounds_and_calls_batched():
    low, high = th.tensor([-0.5, 0.0]), th.tensor([0.5, 2.0])
    calls = []

    def score(c: th.Tensor) -> th.Tensor:
        calls.append(c.clone())
        return c.sum(-1)  # maximum at the upper corner

    res = cem_maximize(
        score,
        low,
        high,
        7,
        n_samples=64,
        n_elites=3,
        n_iterations=3,
        output="best",
        init_std=th.tensor([5.0, 5.0]),
        generator=th.Generator().manual_seed(0),
    )
    assert len(calls) == 3  # one call per iteration, all states and samples at once
    for c in calls:
        assert c.shape == (7, 64, 2)
        assert (c >= low).all() and (c <= high).all()
    # with a huge std a fifth of the samples sit on the corner (a state misses it in all 64 with probability 1e-6)
    th.testing.assert_close(res.actions, high.expand(7, 2))


def test_best_is_best_seen_over_all_iterations():
    calls = []
    score_gen = th.Generator().manual_seed(0)

    def score(c: th.Tensor) -> th.Tensor:
        s = th.randn(c.shape[:2], generator=score_gen)
        calls.append((c, s))
        return s

    res = cem_maximize(score, LOW, HIGH, 10, 16, 4, 3, generator=th.Generator().manual_seed(1))
    all_scores = th.cat([s for _, s in calls], dim=1)
    all_cands = th.cat([c for c, _ in calls], dim=1)
    best_idx = all_scores.argmax(dim=1)
    th.testing.assert_close(res.scores, all_scores.max(dim=1).values)
    th.testing.assert_close(res.actions, all_cands[th.arange(10), best_idx])
    # the best is not always found in the last iteration (the test can tell "best seen" from "best of the last")
    assert (best_idx < 2 * 16).any()


def elite_score(c: th.Tensor) -> th.Tensor:
    """A smooth score with its maximum inside the box at (0.3, -0.5)."""
    return -((c - th.tensor([0.3, -0.5])) ** 2).sum(-1)


@pytest.mark.parametrize("output", ["best", "mean"])
def test_every_iteration_samples_around_the_elites_of_the_previous_one(output):
    """Iteration k samples clip(mean + std * noise) with mean and std (no Bessel correction) of the elites of
    iteration k - 1 (the box centre and half width at first); "mean" returns the mean of the last elites."""
    n_states, n_samples, n_elites, n_iterations = 4, 12, 3, 3
    calls = []

    def score(c: th.Tensor) -> th.Tensor:
        calls.append(c.clone())
        return elite_score(c)

    low, high = th.tensor([-1.0, -2.0]), th.tensor([1.0, 0.0])
    res = cem_maximize(
        score, low, high, n_states, n_samples, n_elites, n_iterations, output=output, generator=th.Generator().manual_seed(0)
    )
    noise_gen = th.Generator().manual_seed(0)  # the same stream of standard normal samples
    mean, std = th.tensor([[0.0, -1.0]]).expand(n_states, 2), th.ones(n_states, 2)
    rows = th.arange(n_states).unsqueeze(1)
    for candidates in calls[:n_iterations]:
        noise = th.randn((n_states, n_samples, 2), generator=noise_gen)
        th.testing.assert_close(candidates, th.clamp(mean.unsqueeze(1) + std.unsqueeze(1) * noise, low, high))
        elites = candidates[rows, elite_score(candidates).topk(n_elites, dim=1).indices]
        mean, std = elites.mean(dim=1), elites.std(dim=1, correction=0)
    if output == "best":
        assert len(calls) == n_iterations
        return
    # "mean": the mean of the last elites, scored in one more call with one candidate per state
    assert len(calls) == n_iterations + 1
    th.testing.assert_close(res.actions, mean)
    th.testing.assert_close(calls[-1], mean.unsqueeze(1))
    th.testing.assert_close(res.scores, elite_score(mean))
    # the mean of all last candidates is elsewhere (the test can tell the elites from all candidates)
    assert (calls[n_iterations - 1].mean(dim=1) - mean).abs().max() > 1e-3


def test_generator_reproducible_and_global_rng():
    a = cem_maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3))
    b = cem_maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3))
    th.testing.assert_close(a.actions, b.actions)
    th.manual_seed(4)
    c = cem_maximize(bimodal, LOW, HIGH, 5)
    th.manual_seed(4)
    d = cem_maximize(bimodal, LOW, HIGH, 5)
    th.testing.assert_close(c.actions, d.actions)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(samples=4, elites=5), r"cem.elites \(5\) must not exceed cem.samples \(4\)"),
        (dict(samples=0), "cem.samples must be a positive integer, got 0"),
        (dict(elites=0), "cem.elites must be a positive integer, got 0"),
        (dict(iterations=0), "cem.iterations must be a positive integer, got 0"),
        (dict(iterations=1.5), "cem.iterations must be a positive integer, got 1.5"),
        (dict(samples=True), "cem.samples must be a positive integer, got True"),
        (dict(output="median"), r"cem.output must be one of \('best', 'mean'\), got 'median'"),
        (dict(dtype="float16"), r"cem.dtype must be one of \('float32', 'bfloat16'\), got 'float16'"),
    ],
)
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CEMSettings(**kwargs)
    with pytest.raises(ValueError, match=match):
        CEMSettings.from_value(kwargs)  # the plain-data form (RL Zoo YAML) gets the same checks


def test_settings_from_plain_data():
    assert CEMSettings.from_value(None) == CEMSettings() == CEMSettings(64, 5, 2, "best", "float32")
    settings = CEMSettings(samples=32, output="mean")
    assert CEMSettings.from_value(settings) is settings
    assert CEMSettings.from_value({"samples": 32, "output": "mean"}) == settings
    assert CEMSettings(**settings.to_dict()) == settings
    with pytest.raises(ValueError, match=r"cem has no setting 'elite' \(did you mean 'elites'\?\); valid names: \['samples'"):
        CEMSettings.from_value({"elite": 4})
    with pytest.raises(ValueError, match="cem must be a CEMSettings, a dict of its fields or None, got 64"):
        CEMSettings.from_value(64)


def test_settings_maximize_is_cem_maximize_with_the_settings():
    settings = CEMSettings(samples=16, elites=4, iterations=3, output="mean")
    a = settings.maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3))
    b = cem_maximize(bimodal, LOW, HIGH, 5, 16, 4, 3, "mean", generator=th.Generator().manual_seed(3))
    assert th.equal(a.actions, b.actions) and th.equal(a.scores, b.scores)


def test_numpy_integer_settings_are_integers():
    """As the package's other integer arguments (batch_size, ...): np.int64(16) from np.arange is a valid count."""
    kwargs = dict(n_samples=np.int64(16), n_elites=np.int32(4), n_iterations=np.int64(2))
    a = cem_maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3), **kwargs)
    b = cem_maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3), n_samples=16, n_elites=4, n_iterations=2)
    assert th.equal(a.actions, b.actions)
    with pytest.raises(ValueError, match=r"n_elites \(17\) must not exceed n_samples \(16\)"):
        cem_maximize(bimodal, LOW, HIGH, 5, n_samples=np.int64(16), n_elites=np.int64(17))
    settings = CEMSettings(samples=np.int64(16), elites=np.int32(4))
    assert (settings.samples, settings.elites) == (16, 4) and type(settings.samples) is int and type(settings.elites) is int


def test_integer_bounds_are_converted_to_float():
    low, high = th.tensor([-1, -1]), th.tensor([1, 1])
    result = cem_maximize(lambda c: -(c**2).sum(-1), low, high, 3, generator=th.Generator().manual_seed(0))
    assert result.actions.dtype == th.get_default_dtype() and result.actions.abs().max() <= 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(low=th.tensor([1.0]), high=th.tensor([-1.0])), r"low <= high, got low=\[1.0\], high=\[-1.0\]"),
        (dict(low=th.tensor([-float("inf")]), high=th.tensor([1.0])), "must be finite"),
        (dict(init_std=th.tensor([-0.5])), r"init_std must be finite and >= 0, got \[-0.5\]"),
        (dict(n_states=0), "n_states"),
    ],
)
def test_bad_box_and_init_std(kwargs, match):
    """A box with low > high used to return the clamped bound silently; a negative std sampled mirrored."""
    arguments = {**dict(low=th.tensor([-1.0]), high=th.tensor([1.0]), n_states=2), **kwargs}
    with pytest.raises(ValueError, match=match):
        cem_maximize(lambda c: c.sum(-1), **arguments)


def test_check_box_false_skips_only_the_box_checks_and_changes_nothing():
    """The policy's per-step calls skip the tensor checks; the result is the same, bit for bit."""
    run = lambda **kw: cem_maximize(bimodal, LOW, HIGH, 5, generator=th.Generator().manual_seed(3), **kw)  # noqa: E731
    checked, unchecked = run(), run(check_box=False)
    assert th.equal(checked.actions, unchecked.actions) and th.equal(checked.scores, unchecked.scores)
    with pytest.raises(ValueError, match="n_states"):  # the argument checks stay
        cem_maximize(bimodal, LOW, HIGH, 0, check_box=False)


def test_score_shape_checked():
    with pytest.raises(ValueError, match="score_fn"):
        cem_maximize(lambda c: c.sum(), LOW, HIGH, 3)


@pytest.mark.parametrize("output", ["best", "mean"])
def test_output_score_fn_scores_the_returned_actions_once(output):
    """The search's scores decide the winner; output_score_fn (e.g. exact where score_fn is low precision) alone,
    once, scores it: for "mean" score_fn is not called on the mean too."""
    calls = {"search": 0, "output": 0}

    def search_score(c: th.Tensor) -> th.Tensor:
        calls["search"] += 1
        return bimodal(c)

    def output_score(c: th.Tensor) -> th.Tensor:
        calls["output"] += 1
        assert c.shape == (5, 1, 1)
        return 10 + bimodal(c)

    plain = cem_maximize(bimodal, LOW, HIGH, 5, 16, 4, 3, output, generator=th.Generator().manual_seed(3))
    result = cem_maximize(
        search_score, LOW, HIGH, 5, 16, 4, 3, output, generator=th.Generator().manual_seed(3), output_score_fn=output_score
    )
    assert calls == {"search": 3, "output": 1}
    assert th.equal(result.actions, plain.actions)
    th.testing.assert_close(result.scores, 10 + plain.scores)
    # CEMSettings.maximize passes it on
    settings = CEMSettings(samples=16, elites=4, iterations=3, output=output)
    again = settings.maximize(
        search_score, LOW, HIGH, 5, generator=th.Generator().manual_seed(3), output_score_fn=output_score
    )
    assert th.equal(again.actions, plain.actions) and th.equal(again.scores, result.scores)
