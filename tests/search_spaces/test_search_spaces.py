"""Contract tests over every search space: names, types, ranges, paper defaults."""

from __future__ import annotations

import math
import warnings
from typing import Any

import annotated_types as at
import optuna
import pytest
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import FixedTrial, FrozenTrial

from algorithms import REGISTRY, make_aligner
from algorithms.errors import ConfigError
from search_spaces import SEARCH_SPACES, derived_params, paper_default_params, suggest

N_TRIALS = 100
#: Upper bound on any trial's max_steps(): no 10,000-step rasters.
MAX_STEPS = 3_000
#: Stage travel (V): no voltage parameter may be suggested above it.
TRAVEL_V = 120.0

NAMES = list(REGISTRY)

optuna.logging.set_verbosity(optuna.logging.WARNING)


@pytest.fixture(scope="module")
def studies() -> dict[str, list[FrozenTrial]]:
    """For each aligner, ~100 seeded random trials whose params all validated."""
    out: dict[str, list[FrozenTrial]] = {}
    for name in NAMES:

        def objective(trial: optuna.Trial, name: str = name) -> float:
            params = suggest(name, trial)
            aligner = make_aligner(name, params.model_dump())  # raises ConfigError if invalid
            assert aligner.params == params
            trial.set_user_attr("max_steps", aligner.max_steps())
            trial.set_user_attr("params", params.model_dump())
            return 0.0

        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
        study.optimize(objective, n_trials=N_TRIALS, catch=())
        out[name] = study.trials
    return out


def _bounds_hold(field: Any, value: float) -> bool:
    """Whether ``value`` satisfies the pydantic field's gt/ge/lt/le constraints."""
    checks = {
        at.Gt: lambda b: value > b.gt,
        at.Ge: lambda b: value >= b.ge,
        at.Lt: lambda b: value < b.lt,
        at.Le: lambda b: value <= b.le,
    }
    return all(checks[type(m)](m) for m in field.metadata if type(m) in checks)


def test_every_registered_aligner_has_a_search_space() -> None:
    assert set(SEARCH_SPACES) == set(REGISTRY)


@pytest.mark.parametrize("name", NAMES)
def test_all_trials_complete_with_valid_params(name: str, studies: dict) -> None:
    trials = studies[name]
    assert len(trials) == N_TRIALS
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)


@pytest.mark.parametrize("name", NAMES)
def test_suggested_names_are_fields_or_declared_derived(name: str, studies: dict) -> None:
    fields = REGISTRY[name].Params.model_fields
    derived = derived_params(name)
    for trial in studies[name]:
        unknown = set(trial.params) - set(fields) - set(derived)
        assert not unknown, f"{name}: suggested names {unknown} are not Params fields"
        model = trial.user_attrs["params"]
        for key, value in trial.params.items():
            if key in derived:
                assert derived[key].to_fields(value) == {
                    f: tuple(model[f]) if isinstance(model[f], list) else model[f]
                    for f in derived[key].fields
                }
            else:
                assert model[key] == value, f"{name}.{key} did not reach the model"


@pytest.mark.parametrize("name", NAMES)
def test_types_match_the_fields(name: str, studies: dict) -> None:
    fields = REGISTRY[name].Params.model_fields
    for trial in studies[name]:
        for key, dist in trial.distributions.items():
            value = trial.params[key]
            if isinstance(dist, IntDistribution):
                assert type(value) is int, f"{name}.{key}={value!r} is not an int"
                if key in fields:
                    assert fields[key].annotation in (int, "int")
            elif isinstance(dist, FloatDistribution):
                assert type(value) is float
                assert fields[key].annotation in (float, "float")


@pytest.mark.parametrize("name", NAMES)
def test_range_extremes_lie_inside_the_valid_range(name: str, studies: dict) -> None:
    cls = REGISTRY[name]
    fields = cls.Params.model_fields
    derived = derived_params(name)
    for trial in studies[name]:
        for key, dist in trial.distributions.items():
            if not isinstance(dist, (FloatDistribution, IntDistribution)):
                continue
            assert dist.low <= dist.high
            for extreme in (dist.low, dist.high):
                if key in derived:
                    cls.Params(**derived[key].to_fields(extreme))  # validates
                else:
                    assert _bounds_hold(fields[key], extreme), (
                        f"{name}.{key}: range end {extreme} outside the field's valid range"
                    )
            if key.endswith("_v"):
                assert 0.0 <= dist.low and dist.high <= TRAVEL_V, f"{name}.{key} exceeds 120 V"


@pytest.mark.parametrize("name", NAMES)
def test_step_budget_stays_reasonable(name: str, studies: dict) -> None:
    worst = max(t.user_attrs["max_steps"] for t in studies[name])
    assert worst <= MAX_STEPS, f"{name}: a trial allows {worst} steps"


@pytest.mark.parametrize("name", NAMES)
def test_log_scale_for_parameters_spanning_decades(name: str, studies: dict) -> None:
    for trial in studies[name]:
        for key, dist in trial.distributions.items():
            if isinstance(dist, FloatDistribution) and dist.low > 0 and dist.high / dist.low >= 30:
                assert dist.log, f"{name}.{key} spans {dist.low}-{dist.high} on a linear scale"


@pytest.mark.parametrize("name", NAMES)
def test_paper_defaults_round_trip_through_fixed_trial(name: str) -> None:
    defaults = paper_default_params(name)
    trial = FixedTrial(defaults)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # FixedTrial warns on a value outside its range
        params = suggest(name, trial)
    assert params == REGISTRY[name].Params()
    assert set(trial.params) == set(defaults)  # every key is asked for


@pytest.mark.parametrize("name", NAMES)
def test_enqueued_paper_defaults_run_as_trial_zero(name: str) -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    defaults = paper_default_params(name)
    study.enqueue_trial(defaults)
    seen: list[Any] = []
    study.optimize(lambda t: seen.append(suggest(name, t)) or 0.0, n_trials=1)
    assert study.trials[0].params == defaults
    assert seen[0] == REGISTRY[name].Params()
    for key, dist in study.trials[0].distributions.items():
        assert dist._contains(dist.to_internal_repr(defaults[key]))


def test_seed_points_map_to_the_paper_grid() -> None:
    derived = derived_params("fix_grad")["seed_points_per_axis"]
    assert derived.to_fields(7) == {"seed_grid_v": (0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0)}
    grid = derived.to_fields(13)["seed_grid_v"]
    assert len(grid) == 13 and grid[0] == 0.0 and grid[-1] == 120.0
    assert all(math.isclose(b - a, 10.0) for a, b in zip(grid, grid[1:]))
    uneven = REGISTRY["fix_grad"].Params(seed_grid_v=(0.0, 50.0, 120.0))
    with pytest.raises(ConfigError, match="seed_grid_v"):
        derived.from_params(uneven)


def test_unknown_aligner_is_a_config_error_listing_known_ones() -> None:
    with pytest.raises(ConfigError, match="'nope'") as info:
        suggest("nope", FixedTrial({}))
    assert all(name in str(info.value) for name in REGISTRY)
    with pytest.raises(ConfigError, match="'nope'"):
        paper_default_params("nope")
