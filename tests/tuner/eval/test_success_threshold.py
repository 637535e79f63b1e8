"""The success threshold of paper 3.5: final true power >= 95 % of the window's maximum.

A stub aligner stops on a chosen grid node of a hand-built window whose node
powers are exact fractions of its maximum (bilinear interpolation returns the
node value at a node), so the accuracy is known without running the simulator:
0.94 must fail, 0.95 and 0.96 succeed. A threshold of 0.9 (or 0.97) fails here.
"""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.base import Aligner, AlignerParams
from algorithms.stage import sample
from tuner.eval.evaluate import EvaluationSettings, run_one
from tuner.eval.profiles import summary_table
from tuner.sim.scenarios import Scenario

#: A power of two, so ``fraction * MAX_W / MAX_W == fraction`` exactly.
MAX_W = 2.0**-17
#: Grid node (x, y) in volts -> fraction of the maximum there.
NODES = {(60, 60): 1.0, (30, 30): 0.94, (40, 40): 0.95, (90, 90): 0.96, (20, 100): 0.90}


def _window() -> Scenario:
    grid = np.zeros((121, 121))
    for (x, y), fraction in NODES.items():
        grid[x, y] = fraction * MAX_W
    return Scenario("stub_x000_y000", "stub", 0, 0, grid, MAX_W, 60.0, 60.0)


def _stub(target_v: tuple[float, float]) -> Aligner:
    class _StopsAt(Aligner):
        """Measures once at the target and stops there."""

        name = "stops_at"
        Params = AlignerParams

        def _search(self, stage, rng) -> None:
            sample(stage, float(target_v[0]), float(target_v[1]))

        def max_steps(self) -> int:
            return 1

    return _StopsAt()


@pytest.mark.parametrize(
    ("node", "fraction", "succeeds"),
    [((30, 30), 0.94, False), ((40, 40), 0.95, True), ((90, 90), 0.96, True),
     ((20, 100), 0.90, False), ((60, 60), 1.0, True)],
)
def test_success_is_accuracy_at_least_95_percent(node, fraction, succeeds) -> None:
    settings = EvaluationSettings(regimes=("HS-H", "LS-NH"), compute="excluded")
    outcome = run_one(_stub(node), _window(), 0, settings)
    assert len(outcome.rows) == 2
    for row in outcome.rows:
        assert (row["final_x"], row["final_y"]) == pytest.approx(node)
        assert row["accuracy"] == pytest.approx(fraction, abs=1e-12)
        assert row["success"] is succeeds
        assert row["error"] == ""


def test_summary_success_rate_counts_the_threshold() -> None:
    """Two runs at 0.94 and 0.96: the summary's success rate is 50 %."""
    import pandas as pd

    settings = EvaluationSettings(regimes=("HS-H",), compute="excluded")
    rows = []
    for seed, node in enumerate([(30, 30), (90, 90)]):
        rows += run_one(_stub(node), _window(), seed, settings).rows
    frame = pd.DataFrame(rows)
    table = summary_table(frame)
    assert table["success_pct"].tolist() == [50.0]
    assert table["mean_accuracy_pct"].iloc[0] == pytest.approx(95.0, abs=1e-9)


def test_a_regime_aware_aligner_is_rebuilt_with_each_regimes_motion_and_its_params() -> None:
    """run_one rebuilds a regime-aware aligner per regime: same params, that regime's
    motion model (found by mutation testing: params or motion dropped went unseen)."""
    from pydantic import Field

    from tuner.eval.regimes import get_regime

    seen: list[tuple[float, object]] = []

    class _Params(AlignerParams):
        target_x_v: float = Field(60.0)

    class _Aware(Aligner):
        name = "aware_stub"
        Params = _Params
        regime_aware = True

        def _search(self, stage, rng) -> None:
            seen.append((self.params.target_x_v, self.motion))
            sample(stage, self.params.target_x_v, 60.0)

        def max_steps(self) -> int:
            return 1

    settings = EvaluationSettings(regimes=("HS-H", "LS-NH"), compute="excluded")
    outcome = run_one(_Aware({"target_x_v": 30.0}), _window(), 0, settings)
    assert [row["regime"] for row in outcome.rows] == ["HS-H", "LS-NH"]
    assert seen == [(30.0, get_regime("HS-H").motion), (30.0, get_regime("LS-NH").motion)]
    assert [p["regime"] for p in [outcome.path, *outcome.extra_paths]] == ["HS-H", "LS-NH"]
