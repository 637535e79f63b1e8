"""The shipped regime constants reproduce the paper's Table 3 for the geometric scans.

Ref-Coarse, Ref-Coarse+Fine and Cross take no compute time to speak of, so their
alignment time depends only on their paths (set by the bundled scans) and the
timing constants. If the bundled scans or the constants change, rerun
``bench/calibrate_regimes.py`` and update :mod:`tuner.eval.regimes`.
"""

from __future__ import annotations

import pytest

from tuner.eval.evaluate import EvaluationSettings, evaluate
from tuner.report.benchmark import paper_tables
from tuner.sim.scenarios import build_suite

GEOMETRIC = ("ref_coarse", "ref_coarse_fine", "cross")


@pytest.fixture(scope="module")
def geometric_summary():
    settings = EvaluationSettings(compute="excluded")
    results = evaluate({name: {} for name in GEOMETRIC}, build_suite(), settings).results
    return results.groupby(["algorithm", "regime"])[["time_au", "steps"]].mean()


@pytest.mark.parametrize("algorithm", GEOMETRIC)
@pytest.mark.parametrize("regime", ["HS-H", "HS-NH", "LS-H", "LS-NH"])
def test_table3_within_5_percent(geometric_summary, algorithm: str, regime: str) -> None:
    paper = paper_tables()
    expected_au = paper["table3_time_au"][algorithm][paper["regimes"].index(regime)]
    ours_au = geometric_summary.loc[(algorithm, regime), "time_au"]
    assert ours_au == pytest.approx(expected_au, rel=0.05)


@pytest.mark.parametrize("algorithm", GEOMETRIC)
def test_table2_steps_within_10_percent(geometric_summary, algorithm: str) -> None:
    expected = paper_tables()["table2_steps"][algorithm][0]
    assert geometric_summary.loc[(algorithm, "HS-H"), "steps"] == pytest.approx(expected, rel=0.10)


def _fitted_cells() -> dict[tuple[str, str], float]:
    """The ``fitted (a.u.)`` column of docs/calibration.md, keyed by (aligner, regime)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[3] / "docs" / "calibration.md").read_text()
    cells = {}
    for line in text.splitlines():
        parts = [p.strip() for p in line.strip().strip("|").split("|")]
        if len(parts) == 5 and parts[0] in GEOMETRIC:
            cells[(parts[0], parts[1])] = float(parts[3])
    return cells


def test_docs_calibration_table_is_complete() -> None:
    cells = _fitted_cells()
    assert sorted(cells) == sorted(
        (a, r) for a in GEOMETRIC for r in ("HS-H", "HS-NH", "LS-H", "LS-NH")
    )


@pytest.mark.parametrize("algorithm", GEOMETRIC)
@pytest.mark.parametrize("regime", ["HS-H", "HS-NH", "LS-H", "LS-NH"])
def test_time_pinned_to_docs_calibration_within_half_a_percent(
    geometric_summary, algorithm: str, regime: str
) -> None:
    """The shipped constants are the fit's rounded: every cell within 0.5 % of the
    fitted value that docs/calibration.md records (Eq. 3 with one settle instead of
    two moves the H cells by more)."""
    fitted_au = _fitted_cells()[(algorithm, regime)]
    ours_au = geometric_summary.loc[(algorithm, regime), "time_au"]
    assert ours_au == pytest.approx(fitted_au, rel=0.005)
