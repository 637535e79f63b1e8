"""``--physics`` on benchmark, tune, align and emulate; approach margins on the command line."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pandas as pd
import pytest
import yaml

from algorithms.config import read_config, write_config
from tuner.cli.export import physics_mismatch
from tuner.cli.main import main
from tuner.sim.physics import IDEAL, REALISTIC

SCENARIO = "scan_01_x060_y060"


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exit_:  # argparse's own errors
            code = int(exit_.code or 0)
    return code, out.getvalue(), err.getvalue()


def assert_one_line_exit_2(code: int, out: str, err: str, fragment: str) -> None:
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("aligntune: error: ")
    assert fragment in err


@pytest.fixture
def config(tmp_path: Path) -> Path:
    """fix_grad with paper defaults, exported for HS-A, no recorded physics."""
    return write_config(tmp_path / "fix_grad-HS-A.yaml", "fix_grad", regime="HS-A")


@pytest.fixture
def bad_physics(tmp_path: Path) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"hysteresis": True, "model_error": 2.0}))
    return path


# --- bad values: one line, exit 2 ------------------------------------------------------


@pytest.mark.parametrize("spec", ["nope", "missing.yaml", "BAD"])
def test_a_bad_physics_is_one_line_and_exit_2_on_every_command(
    spec: str, config: Path, bad_physics: Path, tmp_path: Path
) -> None:
    spec = str(bad_physics) if spec == "BAD" else spec
    fragment = "model_error" if spec == str(bad_physics) else f"physics {spec!r}"
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    commands = [
        ("benchmark", "--physics", spec, "--no-tracking", "--algorithms", "fix_grad"),
        ("tune", "--algorithm", "fix_grad", "--regime", "HS-A", "--trials", "1",
         "--no-tracking", "--storage", storage, "--physics", spec),
        ("tune-all", "--algorithms", "fix_grad", "--regimes", "HS-NH", "--trials", "1",
         "--no-tracking", "--storage", storage, "--physics", spec),
        ("align", "--config", str(config), "--scenario", SCENARIO, "--physics", spec),
        ("emulate", "--scenario", SCENARIO, "--port", "0", "--duration-s", "0",
         "--physics", spec),
    ]
    for argv in commands:
        assert_one_line_exit_2(*run_cli(*argv), fragment)
    assert not (tmp_path / "optuna.db").exists()  # refused before anything was written


def test_margins_on_the_command_line_are_checked(config: Path, tmp_path: Path) -> None:
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    assert_one_line_exit_2(*run_cli(
        "tune", "--algorithm", "fix_grad", "--regime", "HS-H", "--margin-v", "24",
        "--trials", "1", "--no-tracking", "--storage", storage), "is for an approach regime")
    assert_one_line_exit_2(*run_cli(
        "tune-all", "--algorithms", "fix_grad", "--margin-v", "24", "--trials", "1",
        "--no-tracking", "--storage", storage), "has none (add HS-A or LS-A)")
    assert_one_line_exit_2(*run_cli(
        "align", "--config", str(config), "--scenario", SCENARIO, "--regime", "HS-NH@5"),
        "does not approach")
    assert_one_line_exit_2(*run_cli(
        "benchmark", "--regimes", "HS-A@x", "--no-tracking"), "expected a number in 0-120 V")
    assert not (tmp_path / "optuna.db").exists()


# --- align -------------------------------------------------------------------------------


def test_ideal_physics_reproduces_the_run_without_the_flag(config: Path) -> None:
    code, plain_out, err = run_cli("align", "--config", str(config), "--scenario", SCENARIO)
    assert code == 0 and err == ""
    code, ideal_out, err = run_cli("align", "--config", str(config), "--scenario", SCENARIO,
                                   "--physics", "ideal")
    assert code == 0 and err == ""  # tuned on the ideal card, run on it: no warning
    plain, ideal = json.loads(plain_out), json.loads(ideal_out)
    for summary in (plain, ideal):
        summary.pop("time_s"), summary.pop("time_au"), summary.pop("compute_s")  # CPU time
    assert plain == ideal
    assert plain["position_error_v"] == 0.0
    assert (plain["actual_final_x"], plain["actual_final_y"]) == (plain["final_x"],
                                                                  plain["final_y"])


def test_realistic_physics_moves_the_flexure_off_the_command_and_warns(config: Path) -> None:
    code, out, err = run_cli("align", "--config", str(config), "--scenario", SCENARIO,
                             "--physics", "realistic", "--regime", "HS-A@12")
    assert code == 0
    assert err.count("\n") == 1 and err.startswith("aligntune: warning: ")
    assert "tuned under physics 'ideal'" in err and "'realistic'" in err
    summary = json.loads(out)
    assert summary["physics"] == "realistic" and summary["regime"] == "HS-A@12"
    error_v = ((summary["actual_final_x"] - summary["final_x"]) ** 2
               + (summary["actual_final_y"] - summary["final_y"]) ** 2) ** 0.5
    assert summary["position_error_v"] == pytest.approx(error_v)
    # A 12 V approach leaves the large play operators' memory: volts of error, not 0.
    assert summary["position_error_v"] > 1.0


def test_a_config_tuned_under_the_same_physics_does_not_warn(tmp_path: Path) -> None:
    path = write_config(tmp_path / "c.yaml", "fix_grad", regime="HS-NH",
                        provenance={"physics": REALISTIC.model_dump(mode="json")})
    code, out, err = run_cli("align", "--config", str(path), "--scenario", SCENARIO,
                             "--physics", "realistic")
    assert code == 0 and err == ""
    assert json.loads(out)["position_error_v"] > 0.0  # compensated: within the model error
    code, _, err = run_cli("align", "--config", str(path), "--scenario", SCENARIO)
    assert code == 0 and "tuned under physics 'realistic', this run uses 'ideal'" in err


def test_physics_mismatch_compares_the_model_not_the_label() -> None:
    renamed = REALISTIC.model_copy(update={"name": "bench-7"})
    assert physics_mismatch(REALISTIC.model_dump(mode="json"), renamed) is None
    assert physics_mismatch(None, IDEAL) is None
    why = physics_mismatch(REALISTIC.model_dump(mode="json"),
                           REALISTIC.model_copy(update={"creep_gamma": 0.0}))
    assert why is not None and "differs in creep_gamma" in why


# --- benchmark -----------------------------------------------------------------------------


def _benchmark(scans: Path, out: Path, *extra: str) -> pd.DataFrame:
    code, _, err = run_cli("benchmark", "--scans", str(scans), "--algorithms", "fix_grad",
                           "--regimes", "HS-NH,HS-A@24", "--compute", "excluded", "--jobs", "1",
                           "--no-tracking", "--quiet", "--out", str(out), *extra)
    assert code == 0, err
    return pd.read_csv(out / "results.csv")


@pytest.mark.slow
def test_benchmark_ideal_physics_is_the_run_without_the_flag_and_realistic_is_not(
    scans: Path, tmp_path: Path
) -> None:
    plain = _benchmark(scans, tmp_path / "plain")
    ideal = _benchmark(scans, tmp_path / "ideal", "--physics", "ideal")
    pd.testing.assert_frame_equal(plain, ideal)
    assert (plain["position_error_v"] == 0.0).all()
    real = _benchmark(scans, tmp_path / "real", "--physics", "realistic")
    assert len(real) == len(plain) == 2 * 27
    by_regime = real.groupby("regime")["position_error_v"].max()
    assert 0.0 < by_regime["HS-NH"] < 0.5  # the compensation's residual
    assert by_regime["HS-A@24"] > 1.0      # a short approach keeps hysteresis memory


# --- tune -> export -> align -----------------------------------------------------------------


@pytest.mark.slow
def test_tune_records_physics_and_margin_and_the_export_carries_them(
    scans: Path, tmp_path: Path
) -> None:
    storage = f"sqlite:///{tmp_path / 'optuna.db'}"
    code, out, err = run_cli("tune", "--algorithm", "fix_grad", "--regime", "HS-A",
                             "--margin-v", "24", "--physics", "realistic", "--trials", "1",
                             "--scans", str(scans), "--holdout", "1", "--compute", "excluded",
                             "--no-tracking", "--quiet", "--storage", storage)
    assert code == 0, err
    assert "study fix_grad-HS-A@24" in out
    exported = tmp_path / "fix_grad.yaml"
    code, _, err = run_cli("export", "--study-name", "fix_grad-HS-A@24", "--storage", storage,
                           "--out", str(exported))
    assert code == 0, err
    config = read_config(exported)
    assert config.regime == "HS-A@24"
    assert config.provenance["physics"] == REALISTIC.model_dump(mode="json")
    assert config.provenance["regime_constants"]["margin_v"] == 24.0
    code, out, err = run_cli("align", "--config", str(exported), "--scenario", SCENARIO,
                             "--physics", "realistic")
    assert code == 0 and err == ""
    assert json.loads(out)["regime"] == "HS-A@24"
    code, _, err = run_cli("align", "--config", str(exported), "--scenario", SCENARIO)
    assert code == 0 and err.startswith("aligntune: warning: the config was tuned under "
                                        "physics 'realistic', this run uses 'ideal'")


def test_tune_all_applies_the_margin_to_the_approach_regimes_only() -> None:
    import argparse

    from tuner.cli.tune import _config

    args = argparse.Namespace(
        storage="sqlite:///unused.db", sampler="tpe", seed=0, scans=None, holdout=2, seeds=1,
        objectives=["score"], pruner="median", compute="excluded", heartbeat_s=None,
        physics="realistic", margin_v=24.0)
    nh, approach = (_config(args, "fix_grad", r, None) for r in ("HS-NH", "LS-A"))
    assert (nh.regime, nh.score_bounds_au, nh.physics) == ("HS-NH", None, "realistic")
    assert approach.regime == "LS-A@24" and approach.name == "fix_grad-LS-A@24"
    from tuner.eval.profiles import DEFAULT_SCORE_BOUNDS_AU

    assert approach.bounds_au == DEFAULT_SCORE_BOUNDS_AU["LS-A"]
