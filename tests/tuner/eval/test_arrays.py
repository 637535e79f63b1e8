"""Tests of tuner.eval.arrays: array aligners on seeded dies, scored by the die's truth."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms import make_aligner
from algorithms.array_stage import ArrayTrace
from tuner.eval.arrays import (
    ARRAY_COLUMNS,
    ArrayProblem,
    array_problems,
    parse_die_seeds,
    result_columns,
)
from tuner.eval.evaluate import RESULT_COLUMNS, EvaluationSettings, evaluate, run_one
from tuner.eval.regimes import get_regime
from tuner.eval.runs import VERDICT_COLUMNS
from tuner.sim.array_card import ArrayDieSpec, SimulatedArrayStage

TWO = ArrayDieSpec(channels=2)
SETTINGS = EvaluationSettings(regimes=("HS-NH", "HS-H"), compute="excluded")


def test_parse_die_seeds() -> None:
    assert parse_die_seeds("3") == [0, 1, 2]
    assert parse_die_seeds("1000-1002") == [1000, 1001, 1002]
    for bad in ("0", "5-2", "x", "-3", "1-b"):
        with pytest.raises(ValueError, match=repr(bad)):
            parse_die_seeds(bad)


def test_problem_names_and_die() -> None:
    problem = ArrayProblem(7, TWO)
    assert problem.scenario_id == problem.dataset == "die_0007"
    assert problem.die().geometry.channels == 2
    assert [p.die_seed for p in array_problems([3, 4], TWO)] == [3, 4]


def test_run_one_scores_an_array_run_by_the_dies_truth() -> None:
    problem = ArrayProblem(0, TWO)
    outcome = run_one(make_aligner("array_fix_grad"), problem, 0, SETTINGS)
    assert [row["regime"] for row in outcome.rows] == ["HS-NH", "HS-H"]
    # the same run by hand: the aligner on the card, scored where it ended
    die = problem.die()
    trace: ArrayTrace = make_aligner("array_fix_grad").run(SimulatedArrayStage(die), seed=0)
    x_v, y1_v, y2_v = trace.final_v
    powers = np.asarray(die.readings_w(x_v, y1_v, y2_v))
    accuracies = powers / np.asarray(die.truth.own_max_w)
    row = outcome.rows[0]
    assert row["steps"] == trace.steps
    assert (row["final_x"], row["final_y1"], row["final_y2"]) == (x_v, y1_v, y2_v)
    assert row["final_y"] == pytest.approx(0.5 * (y1_v + y2_v))
    assert row["accuracy"] == row["min_accuracy"] == pytest.approx(accuracies.min())
    assert row["success"] == bool(accuracies.min() >= 0.95)
    assert row["uniformity_db"] == pytest.approx(10 * np.log10(powers.max() / powers.min()))
    assert row["channels"] == 2
    # tilt: the actuator difference over the 1000 um baseline, in mrad (8 V/um)
    assert row["final_tilt_mrad"] == pytest.approx((y2_v - y1_v) / 8.0 / 1000.0 * 1e3)
    assert row["die_rotation_mrad"] == pytest.approx(die.die_rotation_rad * 1e3)
    # paths hold [x, y1, y2]; timing is the motion model on those three-actuator moves
    assert outcome.path["moves"] == [list(m) for m in trace.moves_v]
    for out in outcome.rows:
        motion = get_regime(out["regime"]).motion
        expected_s = motion.move_times_s(np.asarray(trace.moves_v), trace.start_v).sum()
        assert out["motion_s"] == pytest.approx(expected_s)
        assert out["compute_s"] == 0.0
    by_regime = {out["regime"]: out["time_s"] for out in outcome.rows}
    assert by_regime["HS-H"] > by_regime["HS-NH"]  # resets when an actuator lowers


def test_single_stage_aligner_runs_on_a_one_channel_die_only() -> None:
    one = ArrayProblem(0, ArrayDieSpec(channels=1))
    row = run_one(make_aligner("fix_grad"), one, 0, SETTINGS).rows[0]
    assert row["channels"] == 1 and row["error"] == ""
    assert row["final_y1"] == row["final_y2"]  # ChannelView: zero tilt
    with pytest.raises(ValueError, match="single-stage"):
        run_one(make_aligner("fix_grad"), ArrayProblem(0, TWO), 0, SETTINGS)


def test_evaluate_adds_the_array_columns_only_to_array_runs() -> None:
    results = evaluate({"array_peak_fit": {}}, array_problems([0], TWO), SETTINGS).results
    assert list(results.columns) == RESULT_COLUMNS + ARRAY_COLUMNS + VERDICT_COLUMNS
    assert len(results) == 2
    assert result_columns([{"algorithm": "cross"}]) == RESULT_COLUMNS + VERDICT_COLUMNS
