"""The paper's gradient methods reproduce its Table 3 (their time is their path: no compute).

Var-Grad and Fix-Grad spend no compute to speak of, so with the calibrated
regime constants their time is set by their paths alone; with the seed cross
visited in the paper's order every cell lands within 10 % of Table 3, and in
grid order the no-hysteresis cells fall 19-21 % short (docs/benchmark/fidelity.md).
"""

from __future__ import annotations

import pytest

from tuner.eval.evaluate import EvaluationSettings, evaluate
from tuner.report.benchmark import paper_tables
from tuner.sim.scenarios import build_suite

GRADIENTS = ("var_grad", "fix_grad")
REGIMES = ("HS-H", "HS-NH", "LS-H", "LS-NH")


def _mean_time_au(params: dict[str, dict]) -> dict[tuple[str, str], float]:
    settings = EvaluationSettings(compute="excluded")
    results = evaluate(params, build_suite(), settings).results
    return results.groupby(["algorithm", "regime"])["time_au"].mean().to_dict()


@pytest.fixture(scope="module")
def paper_order_au() -> dict[tuple[str, str], float]:
    return _mean_time_au({name: {} for name in GRADIENTS})


@pytest.mark.parametrize("algorithm", GRADIENTS)
@pytest.mark.parametrize("regime", REGIMES)
def test_gradient_table3_within_10_percent(paper_order_au, algorithm: str, regime: str) -> None:
    paper = paper_tables()
    expected_au = paper["table3_time_au"][algorithm][paper["regimes"].index(regime)]
    assert paper_order_au[(algorithm, regime)] == pytest.approx(expected_au, rel=0.10)


def test_grid_order_seed_falls_short_of_the_paper_in_ls_nh() -> None:
    listed = _mean_time_au({"fix_grad": {"seed_x_order": "listed"}})
    expected_au = paper_tables()["table3_time_au"]["fix_grad"][REGIMES.index("LS-NH")]
    assert listed[("fix_grad", "LS-NH")] < 0.9 * expected_au
