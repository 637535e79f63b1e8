"""What a person reads: param values at the stage resolution, objective names, renamed metrics."""

from __future__ import annotations

import optuna
import pytest

from tuner.optimize.run import name_metrics
from tuner.tracking.names import (
    attr_name,
    intermediate_metric_name,
    objective_metric_names,
    read_metric,
)
from tuner.tracking.values import param_text


@pytest.mark.parametrize(
    ("name", "value", "text"),
    [
        # 5.98616... V / 0.008 V = 748.27 steps -> 748 steps = 5.984 V
        ("initial_step_v", 5.9861608484564774, "5.984"),
        ("initial_step_v", 4.0, "4.0"),
        ("seed_line_y_v", 68.3871, "68.384"),  # 8548.4 steps -> 8548 x 0.008
        # 10.909 V = 1363.6 steps -> 1364 x 0.008; 21.818 V = 2727.3 steps -> 2727 x 0.008
        ("seed_grid_v", [0.0, 120 / 11, 240 / 11], "[0.0, 10.912, 21.816]"),
        ("step_reduction", 0.6180339887498949, "0.618034"),  # not volts: 6 significant digits
        ("slew_v_per_s", 3317.0, "3317.0"),  # volts per second, not volts
        ("max_iterations", 500, "500"),
        ("remeasure_start", True, "True"),
        ("out_of_bounds", "skip", "skip"),
        ("power_floor_w", 1e-12, "1e-12"),
    ],
)
def test_param_text(name: str, value: object, text: str) -> None:
    assert param_text(name, value) == text


def test_names_of_metrics_and_objectives() -> None:
    assert attr_name("score") == "train_score"
    assert attr_name("success_low") == "success_ci95_low"
    assert attr_name("mean_steps") == "mean_steps"
    assert objective_metric_names(("score",)) == ["train_score"]
    assert objective_metric_names(("success", "time")) == ["success_rate", "median_time_s"]
    assert objective_metric_names(("new_objective",)) == ["new_objective"]
    assert intermediate_metric_name(("score",)) == "intermediate_train_score"
    assert read_metric({"objective": 0.5}, "train_score") == 0.5  # an old run
    assert read_metric({"objective": 0.5, "train_score": 0.7}, "train_score") == 0.7
    assert read_metric({}, "train_score", -1.0) == -1.0


@pytest.mark.parametrize(
    ("objectives", "directions", "names"),
    [(("score",), ["maximize"], ["train_score"]),
     (("success", "time"), ["maximize", "minimize"], ["success_rate", "median_time_s"])],
)
def test_every_study_names_its_objectives(objectives: tuple[str, ...], directions: list[str],
                                          names: list[str]) -> None:
    study = optuna.create_study(directions=directions)
    assert study.metric_names is None  # what optuna-dashboard shows as "Objective 0"
    name_metrics(study, objectives)
    assert study.metric_names == names
    name_metrics(study, objectives)  # a resumed study: unchanged
    assert study.metric_names == names
