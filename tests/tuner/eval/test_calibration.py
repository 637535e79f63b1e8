"""The shipped regime constants reproduce the paper's Table 3 for the geometric scans.

Ref-Coarse, Ref-Coarse+Fine and Cross take no compute time to speak of, so their
alignment time depends only on their paths (set by the bundled scans) and the
timing constants. If the bundled scans or the constants change, rerun
``bench/calibrate_regimes.py`` and update :mod:`tuner.eval.regimes`.
"""

from __future__ import annotations

import pytest

from tuner.report.benchmark import paper_tables
from tuner.eval.evaluate import EvaluationSettings, evaluate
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
