"""Local BO and Global BO (paper Algorithms 4 and 5)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from botorch.acquisition.analytic import ExpectedImprovement, LogExpectedImprovement
from botorch.exceptions.warnings import NumericsWarning

from algorithms.base import REGISTRY, make_aligner
from algorithms.bayesian import GlobalBO, GlobalBOParams, LocalBO, LocalBOParams, Surrogate
from algorithms.errors import ConfigError
from algorithms.stage import Observation


@pytest.fixture(autouse=True)
def _isolated_torch_rng():
    """Tests that call ``Surrogate`` directly draw from torch's global RNG: seed and restore it."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        yield


class FlatStage:
    """Constant power everywhere: nothing can ever improve."""

    bounds_v = (0.0, 120.0)

    def __init__(self) -> None:
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v: float, y_v: float) -> None:
        self.position_v = (x_v, y_v)

    def measure(self) -> float:
        return 1e-5


def test_both_are_registered_and_stochastic() -> None:
    assert REGISTRY["local_bo"] is LocalBO and REGISTRY["global_bo"] is GlobalBO
    assert LocalBO.stochastic and GlobalBO.stochastic


def test_defaults_are_the_papers() -> None:
    local, glob = LocalBOParams(), GlobalBOParams()
    assert (local.n_initial, local.max_iterations, local.patience) == (10, 100, 8)
    assert local.box_half_width_v == 20.0 and local.seed_steps() == 13
    assert (glob.n_initial, glob.max_iterations, glob.patience) == (8, 70, 6)
    assert make_aligner("local_bo").max_steps() == 13 + 9 + 100
    assert make_aligner("global_bo").max_steps() == 78


@pytest.mark.parametrize("name", ["local_bo", "global_bo"])
@pytest.mark.parametrize("field, value", [("n_initial", 0), ("patience", 0),
                                          ("acquisition", "ucb"), ("candidate_step_v", -1.0)])
def test_bad_params_raise_config_error_naming_field_and_value(name, field, value) -> None:
    with pytest.raises(ConfigError, match=rf"{field}={value!r}"):
        make_aligner(name, {field: value})


@pytest.mark.parametrize("name", ["local_bo", "global_bo"])
@pytest.mark.parametrize("peak_v", [(60.0, 60.0), (33.3, 81.7), (97.1, 18.4)])
def test_finds_the_gaussian_peak(name, peak_v, gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(*peak_v, sigma_v=12.0)
    aligner = make_aligner(name)
    trace = aligner.run(stage, seed=0)
    stage.move_to(*trace.final_v)
    assert stage.accuracy() >= 0.95
    assert trace.steps <= aligner.max_steps()
    assert trace.final_v in [trace.moves_v[i] for i in trace.measured_at]  # an observed point


@pytest.mark.parametrize("name", ["local_bo", "global_bo"])
def test_a_seed_reproduces_the_trace(name, gaussian_stage_factory) -> None:
    first = make_aligner(name).run(gaussian_stage_factory(40.0, 70.0), seed=3)
    second = make_aligner(name).run(gaussian_stage_factory(40.0, 70.0), seed=3)
    assert first.moves_v == second.moves_v and first.powers_w == second.powers_w


def test_global_bo_seeds_differ(gaussian_stage_factory) -> None:
    traces = [make_aligner("global_bo").run(gaussian_stage_factory(), seed=s) for s in (0, 1)]
    assert traces[0].moves_v[:8] != traces[1].moves_v[:8]


def test_the_torch_global_rng_is_left_alone(gaussian_stage_factory) -> None:
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    make_aligner("global_bo", {"max_iterations": 2}).run(gaussian_stage_factory(), seed=0)
    assert torch.equal(torch.rand(3), expected)


def test_global_design_is_8_distinct_latin_hypercube_points(gaussian_stage_factory) -> None:
    trace = make_aligner("global_bo", {"max_iterations": 0}).run(gaussian_stage_factory(), 5)
    design = np.array(trace.moves_v[:8])
    assert trace.steps == 8 and len(set(map(tuple, design))) == 8
    assert design.min() >= 0.0 and design.max() <= 120.0
    for axis in range(2):  # one point in each of the 8 strata of each axis
        assert sorted((design[:, axis] // 15).astype(int)) == list(range(8))


def test_local_design_is_seed_plus_random_points_to_reach_n_initial(
    gaussian_stage_factory,
) -> None:
    stage = gaussian_stage_factory(61.0, 59.0)
    trace = make_aligner("local_bo", {"max_iterations": 0}).run(stage, seed=0)
    seed_points = trace.moves_v[:13]
    # best seed point (60, 60): box 40-80 V holds 5 seed points, so 5 random ones follow
    in_box = [p for p in seed_points if all(40.0 <= c <= 80.0 for c in p)]
    assert len(in_box) == 5
    assert trace.steps == 13 + 5
    random_points = trace.moves_v[13:18]
    assert all(40.0 <= c <= 80.0 for p in random_points for c in p)
    assert trace.final_v == (60.0, 60.0)


def test_local_box_is_clipped_to_the_bounds() -> None:
    aligner = make_aligner("local_bo")
    box = aligner.search_box(Observation(0.0, 120.0, 1.0), (0.0, 120.0))
    assert box == ((0.0, 20.0), (100.0, 120.0))


# local: the flat seed's best is its first point (0, 60); the box 0-20 x 40-80 V holds
# 4 seed points, so 6 random points follow: 13 + 6 + patience 8. global: 8 LHS + patience 6.
@pytest.mark.parametrize("name, expected_steps", [("local_bo", 13 + 6 + 8), ("global_bo", 8 + 6)])
def test_patience_stops_early_on_a_flat_surface(name, expected_steps) -> None:
    trace = make_aligner(name).run(FlatStage(), seed=0)
    assert trace.steps == expected_steps


@pytest.mark.parametrize(
    "options",
    [{"outcome_transform": "log"}, {"acquisition": "logei"},
     {"candidate_strategy": "optimize_acqf", "acqf_num_restarts": 2, "acqf_raw_samples": 32}],
    ids=["log", "logei", "optimize_acqf"],
)
def test_options_run_and_find_the_peak(options, gaussian_stage_factory) -> None:
    stage = gaussian_stage_factory(47.5, 66.2, sigma_v=12.0)
    trace = make_aligner("local_bo", {**options, "max_iterations": 25}).run(stage, seed=1)
    stage.move_to(*trace.final_v)
    assert stage.accuracy() >= 0.95


def _fitted_surrogate(
    acquisition: str, gp_backend: str = "closed_form"
) -> tuple[Surrogate, list[Observation]]:
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, 120.0, size=(15, 2))
    observations = [Observation(x, y, float(np.exp(-((x - 50) ** 2 + (y - 70) ** 2) / 800)))
                    for x, y in points]
    surrogate = Surrogate(((0.0, 120.0), (0.0, 120.0)),
                          GlobalBOParams(acquisition=acquisition, candidate_step_v=10.0,
                                         gp_backend=gp_backend))
    surrogate.suggest(observations)
    return surrogate, observations


@pytest.mark.parametrize("acquisition, botorch_class",
                         [("ei", ExpectedImprovement), ("logei", LogExpectedImprovement)])
def test_grid_acquisition_equals_botorch(acquisition, botorch_class) -> None:
    surrogate, observations = _fitted_surrogate(acquisition)
    best_f = torch.tensor(max(o.power_w for o in observations), dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumericsWarning)
        reference = botorch_class(surrogate.model, best_f=best_f)
    with torch.no_grad():
        expected = reference(surrogate.grid.unsqueeze(-2))
    got = surrogate.grid_acquisition(best_f)
    torch.testing.assert_close(got, expected, rtol=1e-6, atol=1e-12)


def test_fits_after_the_first_are_warm_started() -> None:
    surrogate, observations = _fitted_surrogate("ei")
    first = {k: v.clone() for k, v in surrogate.model.named_parameters()}
    surrogate.params = surrogate.params.model_copy(update={"fit_maxiter": 1})
    surrogate.suggest(observations)  # same data, one L-BFGS iteration from the optimum
    for name, value in surrogate.model.named_parameters():
        torch.testing.assert_close(value, first[name], rtol=1e-2, atol=1e-3)


@pytest.mark.parametrize("skip_measured", [True, False])
def test_skip_measured_masks_the_observed_grid_points(skip_measured) -> None:
    # a peak at a measured grid point: unmasked EI re-proposes it, masked EI must not
    observations = [Observation(x, y, float(np.exp(-((x - 60) ** 2 + (y - 60) ** 2) / 200)))
                    for x in (40.0, 50.0, 60.0, 70.0, 80.0) for y in (40.0, 60.0, 80.0)]
    params = GlobalBOParams(candidate_step_v=10.0, skip_measured=skip_measured)
    surrogate = Surrogate(((0.0, 120.0), (0.0, 120.0)), params)
    torch.manual_seed(0)
    x_v, y_v = surrogate.suggest(observations)
    measured = {(o.x_v, o.y_v) for o in observations}
    if skip_measured:
        assert (round(x_v, 6), round(y_v, 6)) not in measured
    else:
        values = surrogate.grid_acquisition(torch.tensor(max(o.power_w for o in observations)))
        best = surrogate.grid[int(torch.argmax(values))] * 120.0
        assert (x_v, y_v) == pytest.approx(tuple(best.tolist()))


@pytest.mark.parametrize("backend", ["closed_form", "botorch"])
def test_refit_every_skips_hyperparameter_fits_between_refits(backend, monkeypatch) -> None:
    import algorithms.bayesian as bayesian
    import algorithms.bo_surrogate as bo_surrogate

    calls: list[int] = []
    real_fit = bo_surrogate.fit_gpytorch_mll

    def counting_fit(*args, **kwargs):
        calls.append(1)
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(bo_surrogate, "fit_gpytorch_mll", counting_fit)
    counts = {}
    for every in (1, 3):
        calls.clear()
        params = bayesian.GlobalBOParams(refit_every=every, max_iterations=9, patience=9,
                                         gp_backend=backend)
        surrogate = bayesian.Surrogate(((0.0, 120.0), (0.0, 120.0)), params)
        observations = [bayesian.Observation(float(x), float(y), 1e-6 * (1 + x + y))
                        for x, y in [(10, 20), (60, 60), (100, 30), (30, 90), (80, 110)]]
        raws = []
        for i in range(7):
            x_v, y_v = surrogate.suggest(observations)
            observations.append(bayesian.Observation(x_v, y_v, 1e-6 * (2 + i)))
            raws.append(surrogate._raw.copy())
        counts[every] = surrogate.fit_count
        if backend == "botorch":
            assert len(calls) == surrogate.fit_count
        if every == 3:  # between refits the hyperparameters stay as they were
            assert np.array_equal(raws[1], raws[0]) and np.array_equal(raws[2], raws[0])
            assert not np.array_equal(raws[3], raws[2])
    # the first fit always runs; then every warm fit (1) or every third (3)
    assert counts[1] == 7
    assert counts[3] == 1 + 2


@pytest.mark.parametrize("name", ["local_bo", "global_bo"])
def test_lean_fitting_changes_no_number_and_restores_what_it_touched(
    name, gaussian_stage_factory, monkeypatch
) -> None:
    import contextlib

    import algorithms.bo_surrogate as bo_surrogate
    from algorithms import botorch_compat

    validate = torch.distributions.Distribution._validate_args
    limits = botorch_compat.current_threadpool_limits()
    params = {"gp_backend": "botorch"}  # the path that fits through BoTorch
    lean = make_aligner(name, params).run(gaussian_stage_factory(40.0, 70.0), seed=3)
    assert torch.distributions.Distribution._validate_args == validate
    assert botorch_compat.current_threadpool_limits() is limits
    monkeypatch.setattr(bo_surrogate, "lean_fitting", contextlib.nullcontext)
    plain = make_aligner(name, params).run(gaussian_stage_factory(40.0, 70.0), seed=3)
    assert lean.moves_v == plain.moves_v and lean.powers_w == plain.powers_w


def test_lean_fitting_still_limits_blas_threads_during_the_fit(monkeypatch) -> None:
    from algorithms import botorch_compat

    seen: list[tuple] = []
    real = botorch_compat.cached_threadpool_limits

    def recording(limits=None, user_api=None):
        seen.append((limits, user_api))
        return real(limits, user_api)

    monkeypatch.setattr(botorch_compat, "cached_threadpool_limits", recording)
    surrogate, observations = _fitted_surrogate("ei", gp_backend="botorch")
    seen.clear()
    surrogate.params = surrogate.params.model_copy(update={"refit_every": 1})
    with botorch_compat.lean_fitting():
        surrogate._data = surrogate._training_data(observations)
        surrogate._botorch_fit(first=False)
    assert seen and set(seen) == {(1, "blas")}


def test_lean_fitting_overlapping_in_threads_restores_everything_at_the_end() -> None:
    import threading

    import gpytorch

    from algorithms import botorch_compat as bayesian
    from algorithms.botorch_compat import current_threadpool_limits

    before = (torch.distributions.Distribution._validate_args,
              current_threadpool_limits(), gpytorch.settings.debug.on())
    first_in, second_in, first_out = threading.Event(), threading.Event(), threading.Event()
    seen_inside: list[tuple] = []

    def first() -> None:
        with bayesian.lean_fitting():
            first_in.set()
            second_in.wait(10)
        first_out.set()  # leaves before the second: the settings must stay lean

    def second() -> None:
        first_in.wait(10)
        with bayesian.lean_fitting():
            second_in.set()
            first_out.wait(10)
            seen_inside.append((torch.distributions.Distribution._validate_args,
                                current_threadpool_limits(),
                                gpytorch.settings.debug.on()))

    threads = [threading.Thread(target=f) for f in (first, second)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(10)
    assert first_out.is_set()
    assert seen_inside == [(False, bayesian.lean_threadpool_limits, False)]
    after = (torch.distributions.Distribution._validate_args,
             current_threadpool_limits(), gpytorch.settings.debug.on())
    assert after == before


def test_local_bo_uses_its_seed_after_the_cross_scan(gaussian_stage_factory) -> None:
    """The 13-point cross scan is deterministic; the random box points after it come
    from the seed: seeds 0 and 1 share the scan and differ right after it, and a
    seed repeats its own moves exactly."""
    params = {"max_iterations": 2}
    traces = {
        seed: make_aligner("local_bo", params).run(gaussian_stage_factory(61.0, 59.0), seed=seed)
        for seed in (0, 1)
    }
    again = make_aligner("local_bo", params).run(gaussian_stage_factory(61.0, 59.0), seed=0)
    assert traces[0].moves_v[:13] == traces[1].moves_v[:13]
    assert traces[0].moves_v[13] != traces[1].moves_v[13]
    assert len(set(traces[0].moves_v[13:18]) & set(traces[1].moves_v[13:18])) == 0
    assert again.moves_v == traces[0].moves_v
