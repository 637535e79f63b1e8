"""Runs scored against the ground truth: rows per regime, errors, stage faults, the pool."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from algorithms.base import Aligner, AlignerParams
from algorithms.stage import sample
from tuner.eval.evaluate import RESULT_COLUMNS, EvaluationSettings, evaluate, make_tasks, run_one
from tuner.eval.regimes import get_regime
from tuner.eval.runs import VERDICT_COLUMNS
from tuner.sim.probe_card import SimulatedStage
from tuner.sim.scenarios import Scenario, build_suite


@pytest.fixture(scope="module")
def suite() -> list[Scenario]:
    return build_suite()


def _gaussian_scenario(peak_v: tuple[float, float] = (70.0, 40.0), nan_at=None) -> Scenario:
    axis = np.arange(121.0)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    grid = 5e-5 * np.exp(-((x - peak_v[0]) ** 2 + (y - peak_v[1]) ** 2) / (2 * 15.0**2))
    if nan_at is not None:
        grid[nan_at] = np.nan
    return Scenario("g_x000_y000", "g", 0, 0, grid, float(np.nanmax(grid)), *peak_v)


class _Explodes(Aligner):
    """Measures twice, then fails like a buggy aligner would."""

    name = "explodes"
    Params = AlignerParams

    def _search(self, stage, rng) -> None:
        sample(stage, 10.0, 10.0)
        sample(stage, 20.0, 10.0)
        raise ZeroDivisionError("bad step")

    def max_steps(self) -> int:
        return 2


def test_one_row_per_aligner_regime_scenario(suite: list[Scenario]) -> None:
    scenarios = suite[:3]
    results = evaluate({"cross": {}, "fix_grad": {}}, scenarios).results
    assert list(results.columns) == RESULT_COLUMNS + VERDICT_COLUMNS
    assert len(results) == 2 * 3 * 4
    per_run = results.groupby(["algorithm", "scenario_id"])
    assert (per_run["steps"].nunique() == 1).all()  # one trace serves every regime
    assert (per_run["final_x"].nunique() == 1).all()
    wide = results.pivot_table(
        index=["algorithm", "scenario_id"], columns="regime", values="motion_s"
    )
    assert (wide["HS-H"] >= wide["HS-NH"] - 1e-12).all()
    assert (wide["LS-NH"] > wide["HS-NH"]).all()
    assert (results["success"] == (results["accuracy"] >= 0.95)).all()
    assert (results["error"] == "").all()


def test_final_power_is_the_ground_truth_at_the_final_position(suite: list[Scenario]) -> None:
    scenario = suite[4]
    row = evaluate({"ref_coarse": {}}, [scenario]).results.iloc[0]
    truth = SimulatedStage(scenario).true_power_w(row["final_x"], row["final_y"])
    assert row["final_power_w"] == pytest.approx(truth)
    assert row["max_power_w"] == scenario.max_power_w
    assert row["accuracy"] == pytest.approx(truth / scenario.max_power_w)
    assert row["steps"] == 961


def test_time_is_motion_plus_compute() -> None:
    settings = EvaluationSettings(compute="fixed", compute_s_per_move=0.01)
    results = evaluate({"cross": {}}, [_gaussian_scenario()], settings).results
    assert np.allclose(results["time_s"], results["motion_s"] + results["compute_s"])
    moves = results["steps"].iloc[0] + 1  # every measurement follows a move, plus the final move
    assert results["compute_s"].iloc[0] == pytest.approx(0.01 * moves)


def test_an_aligner_that_raises_is_recorded_not_fatal() -> None:
    outcome = run_one(_Explodes(), _gaussian_scenario(), 0, EvaluationSettings())
    row = outcome.rows[0]
    assert row["error"].startswith("ZeroDivisionError: bad step")
    assert row["success"] is False
    assert row["steps"] == 2  # the partial trace is kept
    assert outcome.path["moves"] == [[10.0, 10.0], [20.0, 10.0]]


def test_a_nan_measurement_is_a_stage_fault_not_a_success() -> None:
    # The seed cross-scan of fix_grad measures (0, 60) first.
    scenario = _gaussian_scenario(nan_at=(0, 60))
    row = run_one(_make("fix_grad"), scenario, 0, EvaluationSettings()).rows[0]
    assert row["error"].startswith("stage fault:")
    assert "nan" in row["error"]
    assert row["success"] is False


def _make(name: str) -> Aligner:
    from algorithms import make_aligner

    return make_aligner(name)


def test_deterministic_aligners_run_one_seed_stochastic_all() -> None:
    tasks = make_tasks({"cross": {}, "global_bo": {}}, n_scenarios=2, seeds=[0, 1, 2])
    assert sum(t.algorithm == "cross" for t in tasks) == 2
    assert sum(t.algorithm == "global_bo" for t in tasks) == 6


@pytest.mark.slow
def test_process_pool_matches_in_process(suite: list[Scenario]) -> None:
    settings = EvaluationSettings(compute="excluded")
    configs = {"var_grad": {}, "cross": {}}
    serial = evaluate(configs, suite[:6], settings, jobs=1).results
    pooled = evaluate(configs, suite[:6], settings, jobs=2).results
    pd.testing.assert_frame_equal(serial, pooled)


def test_params_with_lists_as_from_an_exported_config(suite: list[Scenario]) -> None:
    from algorithms import make_aligner

    params = make_aligner("fix_grad").params.model_dump(mode="json")  # seed_grid_v is a list
    results = evaluate({"fix_grad": params}, suite[:2]).results
    assert (results["error"] == "").all() and len(results) == 2 * 4


def test_evaluate_runs_regime_aware_aligners_once_per_regime() -> None:
    scenarios = build_suite()[:2]
    ev = evaluate({"peak_fit": {}, "fix_grad": {}}, scenarios, EvaluationSettings())
    results = ev.results
    assert len(results) == 2 * 2 * 4
    # Each peak_fit path names its regime, one per regime and scenario.
    pf_paths = [p for p in ev.paths if p["algorithm"] == "peak_fit"]
    assert sorted((p["scenario_id"], p["regime"]) for p in pf_paths) == sorted(
        (s.scenario_id, r) for s in scenarios for r in ("HS-H", "HS-NH", "LS-H", "LS-NH")
    )
    fg_paths = [p for p in ev.paths if p["algorithm"] == "fix_grad"]
    assert len(fg_paths) == 2 and all("regime" not in p for p in fg_paths)
    # Each regime's row is timed from that regime's own run.
    for path in pf_paths:
        row = results[(results.algorithm == "peak_fit") & (results.regime == path["regime"])
                      & (results.scenario_id == path["scenario_id"])].iloc[0]
        motion = get_regime(path["regime"]).motion
        assert row.motion_s == pytest.approx(motion.move_times_s(np.array(path["moves"])).sum())


def test_physics_runs_each_regime_and_judges_where_the_flexure_is() -> None:
    from tuner.sim.physics import REALISTIC

    scenario = _gaussian_scenario()
    regimes = ("HS-H", "HS-NH", "HS-A")
    plain = EvaluationSettings(regimes=regimes, compute="excluded")
    ideal = evaluate({"fix_grad": {}}, [scenario], plain).results
    assert (ideal["actual_final_x"] == ideal["final_x"]).all()
    assert (ideal["position_error_v"] == 0.0).all()
    no_effects = REALISTIC.model_copy(
        update={"hysteresis": False, "creep_gamma": 0.0, "drift_um_per_min": 0.0}
    )
    same = evaluate({"fix_grad": {}}, [scenario],
                    EvaluationSettings(regimes=regimes, compute="excluded",
                                       physics=no_effects)).results
    pd.testing.assert_frame_equal(ideal, same)  # ideal physics: the paper's card, bit for bit
    real = evaluate({"fix_grad": {}}, [scenario],
                    EvaluationSettings(regimes=regimes, physics=REALISTIC)).results
    assert list(real.columns) == RESULT_COLUMNS + VERDICT_COLUMNS
    assert (real["position_error_v"] > 0.0).all()
    for _, row in real.iterrows():
        stage = SimulatedStage(scenario)
        error_v = np.hypot(row["actual_final_x"] - row["final_x"],
                           row["actual_final_y"] - row["final_y"])
        assert row["position_error_v"] == pytest.approx(error_v)
        # Judged at the actual position (drift of a ~1 s HS run is < 0.01 V).
        truth = stage.true_power_w(row["actual_final_x"], row["actual_final_y"])
        assert row["final_power_w"] == pytest.approx(truth, rel=1e-3)
