"""Search hints: absent they change nothing, good they cut steps, wrong they are recovered from."""

from __future__ import annotations

import hashlib
import json

import pytest

from algorithms import REGISTRY, make_aligner
from algorithms.errors import ConfigError
from algorithms.hints import SearchHint, found_light, hint_axis_v, hint_box_v
from algorithms.motion import MotionModel
from algorithms.stage import Trace
from tests.algorithms.conftest import GaussianStage, Lobe

SINGLE = REGISTRY.of_kind("single")
HINTED = [name for name in SINGLE if REGISTRY[name].uses_hint]

#: Trace digests of every aligner on one noisy Gaussian stage, computed with the
#: code before hints existed (commit 9281553): absent hints must keep them.
PRE_HINT_DIGESTS = {
    "ref_coarse/none": "76094fdfac6528c0",
    "ref_coarse/reset": "76094fdfac6528c0",
    "ref_coarse_fine/none": "bf12d35e914044e8",
    "ref_coarse_fine/reset": "bf12d35e914044e8",
    "cross/none": "4e8c1341eb948280",
    "cross/reset": "4e8c1341eb948280",
    "local_bo/none": "db46563778bfd1ae",
    "local_bo/reset": "db46563778bfd1ae",
    "global_bo/none": "d9e3d1c57824e5f9",
    "global_bo/reset": "d9e3d1c57824e5f9",
    "var_grad/none": "8eaafd50a97ed054",
    "var_grad/reset": "8eaafd50a97ed054",
    "fix_grad/none": "884cb87a3b5114a2",
    "fix_grad/reset": "884cb87a3b5114a2",
    "cost_aware_bo/none": "ad3869e009c301a2",
    "cost_aware_bo/reset": "e39cbd300f910c3d",
    "peak_fit/none": "b08e3725e3a02ce5",
    "peak_fit/reset": "c24e369080eb126f",
}
MOTIONS = {"none": None, "reset": MotionModel(1000.0, 0.002, "reset")}
#: The pre-hint code visited the seed cross in grid order; the paper's seeded aligners
#: now default to Python's set order, so their digests are checked in the listed order.
LISTED_SEED = {"seed_x_order": "listed", "seed_y_order": "listed"}
SET_ORDER_SEEDED = ("local_bo", "var_grad", "fix_grad")


def _digest(trace: Trace) -> str:
    data = [[round(v, 9) for m in trace.moves_v for v in m],
            [round(p * 1e6, 9) for p in trace.powers_w]]
    return hashlib.sha1(json.dumps(data).encode()).hexdigest()[:16]


def _pinned_stage() -> GaussianStage:
    return GaussianStage([Lobe(35.0, 80.0, 18.0)], noise_w=2e-7, seed=1)


@pytest.mark.parametrize("motion", sorted(MOTIONS))
@pytest.mark.parametrize("name", SINGLE)
def test_no_hint_gives_the_pre_hint_trace(name: str, motion: str) -> None:
    params = LISTED_SEED if name in SET_ORDER_SEEDED else None
    aligner = make_aligner(name, params, motion=MOTIONS[motion])
    trace = aligner.run(_pinned_stage(), seed=4, hint=None)
    key = f"{name}/{motion}"
    if key in PRE_HINT_DIGESTS:
        assert _digest(trace) == PRE_HINT_DIGESTS[key]
    assert _digest(aligner.run(_pinned_stage(), seed=4)) == _digest(trace)


@pytest.mark.parametrize("name", [n for n in SINGLE if not REGISTRY[n].uses_hint])
def test_aligners_without_hints_ignore_them(name: str) -> None:
    aligner = make_aligner(name)
    hint = SearchHint(37.0, 78.0, 3.0, power_w=5e-5)
    hinted = aligner.run(_pinned_stage(), 4, hint)
    assert _digest(hinted) == _digest(aligner.run(_pinned_stage(), 4))


def _true_accuracy(stage: GaussianStage, trace: Trace) -> float:
    return stage.true_power_w(*trace.final_v) / stage.lobes[0].peak_w


@pytest.mark.parametrize("name", HINTED)
def test_a_good_hint_cuts_steps_and_keeps_success(name: str) -> None:
    aligner = make_aligner(name, motion=MOTIONS["reset"])
    plain = aligner.run(stage := _pinned_stage(), seed=4)
    hinted_stage = _pinned_stage()
    hinted = aligner.run(hinted_stage, seed=4, hint=SearchHint(38.0, 77.0, 3.0, power_w=5e-5))
    assert hinted.steps < plain.steps
    assert _true_accuracy(hinted_stage, hinted) >= 0.95
    assert _true_accuracy(stage, plain) >= 0.95


@pytest.mark.parametrize("name", HINTED)
def test_a_wrong_hint_falls_back_and_keeps_success(name: str) -> None:
    aligner = make_aligner(name)
    stage = GaussianStage([Lobe(35.0, 80.0, 12.0)], noise_w=2e-7, seed=2)
    hint = SearchHint(105.0, 12.0, 2.0, power_w=5e-5)
    trace = aligner.run(stage, seed=4, hint=hint)
    # The hinted pattern (dark there) came first, the unhinted search after it.
    first = trace.moves_v[0]
    assert abs(first[0] - 105.0) <= hint.half_span_v + 1e-9
    assert abs(first[1] - 12.0) <= hint.half_span_v + 1e-9
    assert _true_accuracy(stage, trace) >= 0.95
    assert trace.steps <= aligner.max_steps() + aligner.hint_steps()


def test_hint_axis_spans_the_uncertainty_and_stays_in_bounds() -> None:
    hint = SearchHint(60.0, 60.0, 4.0, span_sigma=2.5, points_per_line=5)
    assert hint_axis_v(60.0, hint, (0.0, 120.0)) == [50.0, 55.0, 60.0, 65.0, 70.0]
    # Near an edge the pattern shifts inside (same spacing), not clipped onto the bound.
    assert hint_axis_v(115.0, hint, (0.0, 120.0)) == [100.0, 105.0, 110.0, 115.0, 120.0]
    wide = SearchHint(60.0, 60.0, 100.0)
    assert hint_axis_v(10.0, wide, (0.0, 120.0), 3) == [0.0, 60.0, 120.0]
    assert hint_box_v(SearchHint(5.0, 60.0, 2.0), (0.0, 120.0)) == ((0.0, 10.0), (55.0, 65.0))


def test_found_light_against_the_expected_power_or_the_dimmest_reading() -> None:
    hint = SearchHint(60.0, 60.0, 4.0, power_w=1e-5, light_fraction=0.2)
    assert found_light([1e-9, 2.1e-6], hint)
    assert not found_light([1e-9, 1.9e-6], hint)
    relative = SearchHint(60.0, 60.0, 4.0, light_ratio=20.0)
    assert found_light([1e-9, 2.1e-8], relative)
    assert not found_light([1e-9, 1.9e-8], relative)
    assert not found_light([], hint)


@pytest.mark.parametrize("bad", [
    {"sigma_v": 0.0}, {"sigma_v": float("nan")}, {"x_v": float("inf")},
    {"power_w": -1.0}, {"points_per_line": 2}, {"span_sigma": 0.0},
])
def test_bad_hints_name_the_value(bad: dict) -> None:
    fields = {"x_v": 60.0, "y_v": 60.0, "sigma_v": 4.0, **bad}
    with pytest.raises(ConfigError, match=next(iter(bad))):
        SearchHint(**fields)
