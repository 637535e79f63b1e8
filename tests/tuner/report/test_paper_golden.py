"""Paper-benchmark guard: the default benchmark's Tables 2, 4, 5 figures against a golden file.

With ``compute="excluded"`` the benchmark is deterministic, so every aligner's
mean steps (Table 2), mean accuracy (Table 4) and success rate (Table 5) per
paper regime is pinned to ``tests/tuner/report/paper_golden.json``, generated
from main by ``python tests/tuner/report/test_paper_golden.py``. The five
cheap aligners run on all 72 bundled scenarios; Local BO and Global BO (tens
of seconds a run) on a fixed subset of six (every 12th scenario). A change to
the defaults that moves a paper number fails here (the numbers must not change
unless on purpose; then regenerate and say why in the commit).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

GOLDEN = Path(__file__).with_name("paper_golden.json")
CHEAP = ("ref_coarse", "ref_coarse_fine", "cross", "var_grad", "fix_grad")
COSTLY = ("local_bo", "global_bo")
COLUMNS = ("mean_steps", "mean_accuracy_pct", "success_pct", "n_runs")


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
    for algorithm, regimes in golden.items():
        assert sorted(ours[algorithm]) == sorted(regimes), algorithm
        for regime, figures in regimes.items():
            for column, value in figures.items():
                assert ours[algorithm][regime][column] == pytest.approx(value, rel=1e-9), (
                    algorithm, regime, column)


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
