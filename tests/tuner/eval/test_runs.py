"""The run-and-judge kernel: one judge, the partial-trace rule, verdicts and window classes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from algorithms.base import Aligner, AlignerParams
from algorithms.stage import Trace, sample
from algorithms.verdict import Verdict
from tuner.eval.arrays import ArrayProblem, result_columns
from tuner.eval.evaluate import evaluate
from tuner.eval.regimes import get_regime
from tuner.eval.runs import (
    RESULT_COLUMNS,
    SUCCESS_RATIO,
    VERDICT_COLUMNS,
    Attempt,
    EvaluationSettings,
    attempt,
    judge,
    run_one,
    run_problem,
    scenario_window_class,
)
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scenarios import Scenario, build_suite

PEAK_W = 5e-5


def _scenario(max_w: float = PEAK_W, scan_peak_w: float | None = PEAK_W,
              scan_floor_w: float = 1e-9, name: str = "hand") -> Scenario:
    """A Gaussian window of maximum ``max_w`` at (70, 40) V, cut from a scan of ``scan_peak_w``."""
    axis = np.arange(121.0)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    grid = max_w * np.exp(-((x - 70.0) ** 2 + (y - 40.0) ** 2) / (2 * 15.0**2))
    return Scenario(f"{name}_x000_y000", name, 0, 0, grid, float(grid.max()), 70.0, 40.0,
                    scan_peak_w=scan_peak_w, scan_floor_w=scan_floor_w)


class _EndsAt(Aligner):
    """Measures one point and ends there, with a fixed verdict (None: sets none)."""

    name = "ends_at"
    Params = AlignerParams
    target_v = (70.0, 40.0)
    verdict: Verdict | None = None

    def _search(self, stage, rng) -> None:
        sample(stage, *self.target_v)

    def max_steps(self) -> int:
        return 1

    def run(self, stage, seed=0, hint=None) -> Trace:
        trace = super().run(stage, seed, hint)
        trace.verdict = self.verdict
        return trace


class _Explodes(Aligner):
    """Measures twice, then raises."""

    name = "explodes"
    Params = AlignerParams

    def _search(self, stage, rng) -> None:
        sample(stage, 10.0, 10.0)
        sample(stage, 20.0, 10.0)
        raise ZeroDivisionError("bad step")

    def max_steps(self) -> int:
        return 2


def _ends_at(target_v: tuple[float, float], verdict: Verdict | None) -> Aligner:
    aligner = _EndsAt()
    aligner.target_v = target_v
    aligner.verdict = verdict
    return aligner


def _row(aligner: Aligner, scenario: Scenario) -> dict:
    settings = EvaluationSettings(regimes=("HS-NH",), compute="excluded")
    return run_one(aligner, scenario, 0, settings).rows[0]


# ----------------------------------------------------------------------------- judge


def test_judge_is_the_ratio_against_the_threshold() -> None:
    done = Attempt(Trace(), "", Verdict())
    assert judge(done, SUCCESS_RATIO * 2e-6, 2e-6).success
    assert not judge(done, 0.949 * 2e-6, 2e-6).success
    assert judge(done, 1e-6, 2e-6).accuracy == pytest.approx(0.5)
    assert judge(done, 1e-6, 0.0).accuracy == 0.0  # a window without power
    raised = Attempt(Trace(), "ZeroDivisionError: x", Verdict("suspect", reason="error"))
    assert not judge(raised, 2e-6, 2e-6).success  # an error is a failure at any power


def test_attempt_keeps_the_partial_trace_and_calls_the_error_suspect() -> None:
    stage = SimulatedStage(_scenario())
    run = attempt(_Explodes(), stage, seed=0)
    assert run.trace.steps == 2 and run.trace.moves_v == [(10.0, 10.0), (20.0, 10.0)]
    assert run.error.startswith("ZeroDivisionError: bad step")
    assert run.verdict == Verdict("suspect", reason="error")


def test_attempt_without_a_partial_trace_gets_an_empty_one() -> None:
    class _Bare:
        def run(self, stage, seed=0):
            raise RuntimeError("no trace")

    run = attempt(_Bare(), SimulatedStage(_scenario()), seed=0)  # type: ignore[arg-type]
    assert run.trace.steps == 0 and run.error.startswith("RuntimeError: no trace")


def test_an_aligner_without_a_verdict_counts_as_ok() -> None:
    run = attempt(_ends_at((70.0, 40.0), None), SimulatedStage(_scenario()), seed=0)
    assert run.verdict == Verdict()


# ----------------------------------------------------------------------------- rows


def test_verdict_columns_of_a_run_that_raised() -> None:
    row = _row(_Explodes(), _scenario())
    assert row["verdict"] == "suspect" and row["verdict_reason"] == "error"
    assert row["at_stroke_edge"] is False
    assert row["coarse_move_x_um"] == 0.0 and row["coarse_move_y_um"] == 0.0
    assert row["recovery_rung"] == "" and row["window_class"] == "lit"
    assert row["success"] is False and row["steps"] == 2


def test_the_aligners_own_verdict_reaches_the_row() -> None:
    said = Verdict("suspect", reason="not_local_max", at_stroke_edge=True,
                   coarse_move_x_um=-1.5, coarse_move_y_um=2.0, rung="raster")
    row = _row(_ends_at((70.0, 40.0), said), _scenario())
    assert (row["verdict"], row["verdict_reason"], row["at_stroke_edge"]) == (
        "suspect", "not_local_max", True)
    assert (row["coarse_move_x_um"], row["coarse_move_y_um"], row["recovery_rung"]) == (
        -1.5, 2.0, "raster")
    assert row["success"]  # the truth's judgement is independent of the verdict


@pytest.mark.parametrize(
    ("max_w", "scan_peak_w", "scan_floor_w", "expected"),
    [
        (5e-5, 5e-5, 1e-9, "lit"),  # the scan's brightest window
        (5e-6, 5e-5, 1e-9, "lit"),  # exactly 10 % of the scan's peak
        (4e-6, 5e-5, 1e-9, "ambiguous"),  # 8 %: neither lit nor dark
        (2e-9, 5e-5, 1e-9, "dark"),  # < 1 % of the peak and < 3 floors
        (2e-9, 5e-5, 0.5e-9, "ambiguous"),  # < 1 % of the peak but 4 floors
        (2e-9, None, 0.0, "lit"),  # the scan is unknown: taken as lit
    ],
)
def test_window_class_of_hand_made_scenarios_through_the_kernel(
    max_w: float, scan_peak_w: float | None, scan_floor_w: float, expected: str
) -> None:
    scenario = _scenario(max_w, scan_peak_w, scan_floor_w)
    assert scenario_window_class(scenario) == expected
    assert _row(_ends_at((70.0, 40.0), None), scenario)["window_class"] == expected


def test_results_frame_appends_the_verdict_columns_last() -> None:
    scenarios = [_scenario(), _scenario(2e-9, PEAK_W, 1e-9, name="dim")]
    results = evaluate({"cross": {}}, scenarios,
                       EvaluationSettings(regimes=("HS-H",), compute="excluded")).results
    assert list(results.columns) == RESULT_COLUMNS + VERDICT_COLUMNS
    by_id = dict(zip(results["scenario_id"], results["window_class"]))
    assert by_id == {"hand_x000_y000": "lit", "dim_x000_y000": "dark"}
    assert set(results["verdict"]) <= {"ok", "suspect", "no_light"}


def test_array_rows_end_with_the_verdict_columns() -> None:
    rows = [{"channels": 2}]
    assert result_columns(rows)[-len(VERDICT_COLUMNS):] == VERDICT_COLUMNS
    assert result_columns([{}]) == RESULT_COLUMNS + VERDICT_COLUMNS


def test_runs_dispatch_on_the_problem_type() -> None:
    settings = EvaluationSettings(regimes=("HS-NH",), compute="excluded")
    regimes = [get_regime("HS-NH")]
    with pytest.raises(TypeError, match="no runner for a problem of type str"):
        run_problem("scan_01", _Explodes(), 0, settings, regimes)
    assert ArrayProblem in run_problem.registry and Scenario in run_problem.registry


def test_all_72_bundled_windows_are_lit() -> None:
    suite = build_suite()
    assert len(suite) == 72
    assert {scenario_window_class(s) for s in suite} == {"lit"}
    for scenario in suite:
        assert scenario.scan_peak_w is not None and scenario.scan_peak_w >= scenario.max_power_w
        assert 0.0 <= scenario.scan_floor_w < scenario.scan_peak_w


def test_the_scenario_floor_is_the_windows_module_rule() -> None:
    from tuner.eval.windows import scan_floor_w
    from tuner.sim.scans import bundled_scans_dir, list_scan_files, read_scan

    scan = read_scan(list_scan_files(bundled_scans_dir())[0])
    suite = [s for s in build_suite() if s.dataset == scan.name]
    assert {s.scan_floor_w for s in suite} == {scan_floor_w(scan.power_w)}


def test_a_frame_of_verdict_rows_reads_back_from_csv(tmp_path) -> None:
    results = evaluate({"fix_grad": {}}, [_scenario()],
                       EvaluationSettings(regimes=("HS-H",), compute="excluded")).results
    results.to_csv(tmp_path / "r.csv", index=False)
    back = pd.read_csv(tmp_path / "r.csv", keep_default_na=False)
    assert list(back.columns[-len(VERDICT_COLUMNS):]) == VERDICT_COLUMNS
    assert back.loc[0, "verdict"] == "ok" and back.loc[0, "window_class"] == "lit"
