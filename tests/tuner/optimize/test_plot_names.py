"""The parent run's Optuna plots name the objective (not Optuna's "Objective Value")."""

from __future__ import annotations

from pathlib import Path

import matplotlib.figure
import optuna
import pytest

from tuner.optimize.run import _optuna_plots, name_metrics


def test_optimization_history_names_the_objective(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    study = optuna.create_study(direction="minimize")
    name_metrics(study, ("expected_s",))
    for value, x in ((3.0, 0.1), (2.0, 0.5), (2.5, 0.9)):
        study.add_trial(optuna.trial.create_trial(
            value=value, params={"x": x},
            distributions={"x": optuna.distributions.FloatDistribution(0.0, 1.0)}))
    labels: dict[str, list[str]] = {}
    save = matplotlib.figure.Figure.savefig

    def record(figure: matplotlib.figure.Figure, path: object, **kwargs: object) -> None:
        labels[Path(str(path)).name] = [a.get_ylabel() for a in figure.axes] + [
            a.get_title() for a in figure.axes]
        save(figure, path, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    written = _optuna_plots(study, tmp_path)
    assert tmp_path / "optimization_history.png" in written
    assert labels["optimization_history.png"][0] == "expected_s_per_die"
    assert "expected_s_per_die (minimized)" in labels["optimization_history.png"][1]
    assert study.metric_names == ["expected_s_per_die"]
