"""One contract suite over every registered aligner (BO aligners join once registered).

Skips go by declared capability (``Aligner.stochastic``, ``Aligner.stage_kind``),
never by name: aligners of a fiber array (``stage_kind == "array"``) run their own
contract suite on an array stage (``tests/algorithms/test_array_aligners.py``).
"""

from __future__ import annotations

import pytest

from algorithms.base import REGISTRY, Aligner, AlignerParams, make_aligner
from algorithms.stage import STAGE_MAX_V, STAGE_MIN_V

NAMES = sorted(REGISTRY)
PEAKS_V = [(60.0, 60.0), (35.0, 80.0), (90.0, 40.0)]


@pytest.fixture(params=NAMES)
def aligner(request: pytest.FixtureRequest) -> Aligner:
    return make_aligner(request.param)


def _needs_single_stage(aligner: Aligner) -> None:
    if aligner.stage_kind != "single":
        pytest.skip(f"{aligner.name} needs stage_kind={aligner.stage_kind!r}")


def test_the_paper_aligners_are_registered() -> None:
    assert {"ref_coarse", "ref_coarse_fine", "cross", "var_grad", "fix_grad"} <= set(REGISTRY)


def test_registry_name_matches_the_class(aligner: Aligner) -> None:
    assert REGISTRY[aligner.name] is type(aligner)
    assert issubclass(aligner.Params, AlignerParams)


def test_every_parameter_is_documented(aligner: Aligner) -> None:
    undocumented = [n for n, f in aligner.Params.model_fields.items() if not f.description]
    assert undocumented == []


def test_params_round_trip(aligner: Aligner) -> None:
    params = aligner.params
    assert type(aligner)(params.model_dump()).params == params
    assert aligner.Params.model_validate_json(params.model_dump_json()) == params


def test_params_are_frozen(aligner: Aligner) -> None:
    field = next(iter(aligner.Params.model_fields))
    with pytest.raises(Exception, match="frozen"):
        setattr(aligner.params, field, getattr(aligner.params, field))


@pytest.mark.parametrize("peak_v", PEAKS_V, ids=lambda p: f"{p[0]:g}-{p[1]:g}")
def test_finds_a_plain_gaussian_peak_within_budget_and_bounds(
    aligner: Aligner, gaussian_stage_factory, peak_v
) -> None:
    _needs_single_stage(aligner)
    stage = gaussian_stage_factory(*peak_v)
    trace = aligner.run(stage, seed=0)
    assert 0 < trace.steps <= aligner.max_steps()
    assert all(
        STAGE_MIN_V <= x <= STAGE_MAX_V and STAGE_MIN_V <= y <= STAGE_MAX_V
        for x, y in trace.moves_v
    )
    # the trace ends with a move, made after the last measurement
    assert trace.measured_at[-1] < len(trace.moves_v) - 1
    assert trace.final_v == stage.position_v
    assert stage.accuracy() >= 0.95


def test_reproducible_for_a_seed(aligner: Aligner, gaussian_stage_factory) -> None:
    _needs_single_stage(aligner)
    runs = [
        aligner.run(gaussian_stage_factory(47.0, 71.0, noise_w=1e-7, seed=3), seed=5)
        for _ in range(2)
    ]
    assert runs[0].moves_v == runs[1].moves_v
    assert runs[0].powers_w == runs[1].powers_w


def test_deterministic_aligners_ignore_the_seed(aligner: Aligner, gaussian_stage_factory) -> None:
    _needs_single_stage(aligner)
    if aligner.stochastic:
        pytest.skip(f"{aligner.name} declares itself stochastic")
    first = aligner.run(gaussian_stage_factory(47.0, 71.0), seed=1)
    second = aligner.run(gaussian_stage_factory(47.0, 71.0), seed=2)
    assert first.moves_v == second.moves_v


def test_max_steps_is_a_positive_int(aligner: Aligner) -> None:
    assert isinstance(aligner.max_steps(), int)
    assert aligner.max_steps() > 0
