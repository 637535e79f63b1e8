"""Paper-benchmark guard: the default benchmark's Tables 2, 4, 5 figures against a golden file.

With ``compute="excluded"`` the benchmark is deterministic, so every aligner's
mean steps (Table 2), mean accuracy (Table 4) and success rate (Table 5) per
paper regime is pinned to ``tests/tuner/report/paper_golden.json``, generated
from main by ``python tests/tuner/report/test_paper_golden.py``. The five
cheap aligners run on all 72 bundled scenarios; Local BO and Global BO (tens
of seconds a run) on a fixed subset of six (every 12th scenario). A change to
the defaults that moves a paper number fails here (the numbers must not change
unless on purpose; then regenerate and say why in the commit).

Across CPUs the figures may move by a tie-break: numpy's AVX2 and AVX-512 kernels
round the RBF reconstruction's last bit differently, a cell clipped to the
measured peak ties with its neighbour on one machine and not on another, and a
gradient step goes the other way. The tolerances below (``TOLERANCE``) are a few
such tie-breaks over 72 runs; a change of an aligner's rule moves the figures by
far more (a one-rule change to Fix-Grad's step moved its mean steps by > 10 %).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

GOLDEN = Path(__file__).with_name("paper_golden.json")
CHEAP = ("ref_coarse", "ref_coarse_fine", "cross", "var_grad", "fix_grad")
COSTLY = ("local_bo", "global_bo")
COLUMNS = ("mean_steps", "mean_accuracy_pct", "success_pct", "n_runs")
#: Per column, ``pytest.approx`` arguments: 1.5 % of the mean steps (one run's ~25 extra steps of
#: 72), 0.1 point of accuracy, one run of 72 in success, and the run count exactly.
TOLERANCE = {
    "mean_steps": {"rel": 0.015},
    "mean_accuracy_pct": {"abs": 0.1},
    "success_pct": {"abs": 100.0 / 72 + 1e-9},
    "n_runs": {"abs": 0},
}


def compute() -> dict[str, dict[str, dict[str, float]]]:
    """{algorithm: {regime: {column: value}}} of the default benchmark (compute excluded)."""
    from tuner.eval.evaluate import EvaluationSettings, evaluate
    from tuner.eval.profiles import PAPER_ORDER, summary_table
    from tuner.sim.scenarios import build_suite

    assert set(PAPER_ORDER) == set(CHEAP) | set(COSTLY)
    suite = build_suite()
    settings = EvaluationSettings(compute="excluded")
    out: dict[str, dict[str, dict[str, float]]] = {}
    for names, scenarios in ((CHEAP, suite), (COSTLY, suite[::12])):
        results = evaluate({name: {} for name in names}, scenarios, settings).results
        for row in summary_table(results).to_dict("records"):
            out.setdefault(row["algorithm"], {})[row["regime"]] = {
                c: float(row[c]) for c in COLUMNS}
    return out


@pytest.mark.slow
def test_paper_tables_2_4_5_match_the_golden_file() -> None:
    golden = json.loads(GOLDEN.read_text())
    ours = compute()
    assert sorted(ours) == sorted(golden)
    misses = []
    for algorithm, regimes in golden.items():
        assert sorted(ours[algorithm]) == sorted(regimes), algorithm
        for regime, figures in regimes.items():
            for column, value in figures.items():
                mine = ours[algorithm][regime][column]
                if mine != pytest.approx(value, **TOLERANCE[column]):
                    misses.append((algorithm, regime, column, mine, value))
    assert not misses, f"(algorithm, regime, column, ours, golden): {misses}"


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
