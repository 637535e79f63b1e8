"""The "missing travel" of the paper's aligners: our Table 3 against the paper's, decomposed.

Reads a benchmark run (``aligntune benchmark --out DIR --no-tracking --save-paths``:
``DIR/results.csv`` and ``DIR/paths.jsonl``) and prints, per aligner and paper
regime, our mean time against the paper's (Table 3), the gap in a.u. and seconds,
the gap as volts of travel at the regime's slew rate, our mean travel (volts
driven under Eq. 2-3, resets included), settles and resets, and our steps
against the paper's (Table 2).

Under Eq. 2-3 a run's motion time is ``D / v + N * t_settle`` (``D`` volts
driven, ``N`` settles), so the gap of one hysteresis mode at the two speeds is
two equations in two unknowns; the second table solves them per aligner and
mode: the extra volts ``dD`` and extra settles ``dN`` the paper's paths would
have, and, as the alternative reading, ``dD`` and a constant ``dC`` seconds per
run (compute or a fixed overhead, the same at both speeds).

``--hypothesis NAME`` re-times every saved path after a transform of the path
(a move the paper's runs may make and ours do not) and prints the same tables,
so each hypothesis's share of the gap is the change in ``dD``; the transforms
that need the aligner itself to change (BO's acquisition) are measured by a
benchmark run of the changed code instead.

Run: ``python bench/bench_fidelity.py DIR [--hypothesis NAME] [--markdown]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from tuner.eval.regimes import PAPER_REGIMES, SECONDS_PER_AU, Regime, get_regime
from tuner.report.benchmark import paper_tables

PAPER_SEVEN = ("ref_coarse", "ref_coarse_fine", "cross", "local_bo", "global_bo",
               "var_grad", "fix_grad")
ORIGIN_V = (0.0, 0.0)

PathTransform = Callable[[np.ndarray], np.ndarray]


def _return_to_origin(moves_v: np.ndarray) -> np.ndarray:
    """The run ends with a move back to the origin (ready for the next die)."""
    return np.vstack([moves_v, [ORIGIN_V]])


def _no_final_move(moves_v: np.ndarray) -> np.ndarray:
    """The run ends at its last measurement (no final move to the best point)."""
    return moves_v[:-1]


def _seed_y_descending(moves_v: np.ndarray) -> np.ndarray:
    """The seed cross's Y arm visited from 120 V down to 0 V (13-point seed only)."""
    out = moves_v.copy()
    out[7:13] = out[7:13][::-1]
    return out


#: Python's iteration order of the seed's axis values as sets (``set(grid)``, and
#: ``set(grid) - {60}`` for the Y arm), as indices into the sorted values.
# {0, 20, ..., 120} built item by item: 0, 80, 100, 20, 40, 120, 60
_SET_ORDER_X = [0, 4, 5, 1, 2, 6, 3]
# for v in {0, 20, ..., 120}: 0, 100, 40, 80, 20, 120, 60
_FROZENSET_ORDER_X = [0, 5, 2, 4, 1, 6, 3]
_SET_ORDER_Y = [0, 4, 2, 3, 1, 5]  # {0, 20, 40, 80, 100, 120}: 0, 100, 40, 80, 20, 120


def _seed_y_set_order(moves_v: np.ndarray) -> np.ndarray:
    """The seed's Y arm visited in the iteration order of ``set(grid) - {60}``."""
    out = moves_v.copy()
    out[7:13] = moves_v[7:13][_SET_ORDER_Y]
    return out


def _seed_x_set_order(moves_v: np.ndarray) -> np.ndarray:
    """The seed's X arm visited in the iteration order of ``set(grid)``."""
    out = moves_v.copy()
    out[0:7] = moves_v[0:7][_SET_ORDER_X]
    return out


def _seed_x_frozenset_order(moves_v: np.ndarray) -> np.ndarray:
    """The seed's X arm in the order ``for v in {0, 20, ..., 120}`` iterates (a frozenset)."""
    out = moves_v.copy()
    out[0:7] = moves_v[0:7][_FROZENSET_ORDER_X]
    return out


def _seed_both_set_order(moves_v: np.ndarray) -> np.ndarray:
    """Both arms of the seed visited in set iteration order."""
    return _seed_y_set_order(_seed_x_set_order(moves_v))


def _lhs_longest_order(moves_v: np.ndarray, n_design: int = 8) -> np.ndarray:
    """Global BO's Latin-hypercube points measured in the order that travels furthest
    (an upper bound on what the order of the initial design can explain)."""
    design = moves_v[:n_design]
    after = moves_v[n_design] if len(moves_v) > n_design else design[-1]
    orders = np.array(list(itertools.permutations(range(n_design))))
    tours = np.concatenate([np.broadcast_to(ORIGIN_V, (len(orders), 1, 2)), design[orders],
                            np.broadcast_to(after, (len(orders), 1, 2))], axis=1)
    lengths = np.hypot(*np.moveaxis(np.diff(tours, axis=1), 2, 0)).sum(axis=1)
    out = moves_v.copy()
    out[:n_design] = design[orders[int(np.argmax(lengths))]]
    return out


def _lhs_sorted_x(moves_v: np.ndarray, n_design: int = 8) -> np.ndarray:
    """Global BO's Latin-hypercube points measured in ascending x (then y), not as drawn."""
    out = moves_v.copy()
    design = moves_v[:n_design]
    out[:n_design] = design[np.lexsort((design[:, 1], design[:, 0]))]
    return out


HYPOTHESES: dict[str, PathTransform] = {
    "lhs_longest_order": _lhs_longest_order,
    "lhs_sorted_x": _lhs_sorted_x,
    "seed_y_set_order": _seed_y_set_order,
    "seed_x_set_order": _seed_x_set_order,
    "seed_both_set_order": _seed_both_set_order,
    "seed_x_frozenset_order": _seed_x_frozenset_order,
    "return_to_origin": _return_to_origin,
    "no_final_move": _no_final_move,
    "seed_y_descending": _seed_y_descending,
}
SEEDED = ("local_bo", "var_grad", "fix_grad")
#: Transforms that only make sense for some aligners (others keep their path).
APPLIES_TO: dict[str, tuple[str, ...]] = {
    "lhs_longest_order": ("global_bo",),
    "lhs_sorted_x": ("global_bo",),
    **{name: SEEDED for name in ("seed_y_descending", "seed_y_set_order", "seed_x_set_order",
                                 "seed_both_set_order", "seed_x_frozenset_order")},
}


def _unit_regime(hysteresis: str, distance: bool) -> Regime:
    """A regime whose time is the volts driven (``distance``) or the number of settles."""
    if distance:
        return Regime("unit-distance", 1.0, 0.0, hysteresis)
    return Regime("unit-settle", 1e300, 1.0, hysteresis)


def path_features(moves_v: np.ndarray, regime: Regime) -> dict[str, float]:
    """Volts driven (resets included), settles, resets and motion seconds of one path."""
    d = _unit_regime(regime.hysteresis, True).motion.move_times_s(moves_v, ORIGIN_V)
    n = _unit_regime(regime.hysteresis, False).motion.move_times_s(moves_v, ORIGIN_V)
    return {
        "travel_v": float(d.sum()),
        "settles": float(n.sum()),
        "resets": float(n.sum() - len(moves_v)),
        "motion_s": float(regime.motion.move_times_s(moves_v, ORIGIN_V).sum()),
    }


def load_paths(run_dir: Path, hypothesis: str | None) -> dict[tuple[str, str, int], np.ndarray]:
    """Every saved path, keyed by (algorithm, scenario, seed), after the hypothesis's transform."""
    transform = HYPOTHESES[hypothesis] if hypothesis else None
    only = APPLIES_TO.get(hypothesis or "", PAPER_SEVEN)
    paths = {}
    with (run_dir / "paths.jsonl").open() as handle:
        for line in handle:
            record = json.loads(line)
            if record["algorithm"] not in PAPER_SEVEN:
                continue
            moves = np.asarray(record["moves"], dtype=float).reshape(-1, 2)
            if transform is not None and record["algorithm"] in only:
                moves = transform(moves)
            paths[(record["algorithm"], record["scenario_id"], int(record["seed"]))] = moves
    return paths


def per_cell(run_dir: Path, hypothesis: str | None = None) -> pd.DataFrame:
    """One row per aligner x paper regime: ours against the paper and the gap's features."""
    results = pd.read_csv(run_dir / "results.csv")
    results = results[results["algorithm"].isin(PAPER_SEVEN)
                      & results["regime"].isin(PAPER_REGIMES)]
    paths = load_paths(run_dir, hypothesis)
    paper = paper_tables()
    rows = []
    for (algorithm, regime_name), group in results.groupby(["algorithm", "regime"]):
        regime = get_regime(regime_name)
        feats = pd.DataFrame([
            path_features(paths[(algorithm, r.scenario_id, int(r.seed))], regime)
            for r in group.itertuples()])
        time_s = feats["motion_s"].to_numpy() + group["compute_s"].to_numpy()
        column = PAPER_REGIMES.index(regime_name)
        paper_au = paper["table3_time_au"][algorithm][column]
        ours_au = float(time_s.mean()) / SECONDS_PER_AU
        gap_s = (paper_au - ours_au) * SECONDS_PER_AU
        rows.append({
            "algorithm": algorithm, "regime": regime_name,
            "ours_au": ours_au, "paper_au": paper_au,
            "gap_pct": 100.0 * (ours_au / paper_au - 1.0),
            "gap_s": gap_s, "gap_v_at_slew": gap_s * regime.slew_v_per_s,
            "travel_v": feats["travel_v"].mean(), "settles": feats["settles"].mean(),
            "resets": feats["resets"].mean(), "compute_s": group["compute_s"].mean(),
            "steps": group["steps"].mean(),
            "paper_steps": paper["table2_steps"][algorithm][column],
        })
    frame = pd.DataFrame(rows)
    order = {name: i for i, name in enumerate(PAPER_SEVEN)}
    return frame.sort_values(["algorithm", "regime"], key=lambda s: s.map(
        lambda v: order.get(v, PAPER_REGIMES.index(v) if v in PAPER_REGIMES else 99))
    ).reset_index(drop=True)


def decompose(cells: pd.DataFrame) -> pd.DataFrame:
    """Per aligner and hysteresis mode: the extra volts and settles (or constant seconds)
    that close the gap at both speeds at once."""
    rows = []
    for algorithm, group in cells.groupby("algorithm", sort=False):
        gaps = dict(zip(group["regime"], group["gap_s"]))
        for mode in ("H", "NH"):
            hs, ls = get_regime(f"HS-{mode}"), get_regime(f"LS-{mode}")
            rhs = np.array([gaps[hs.name], gaps[ls.name]])
            settle = np.array([[1 / hs.slew_v_per_s, hs.settle_s],
                               [1 / ls.slew_v_per_s, ls.settle_s]])
            constant = np.array([[1 / hs.slew_v_per_s, 1.0], [1 / ls.slew_v_per_s, 1.0]])
            d_v, d_n = np.linalg.solve(settle, rhs)
            d_v2, d_c = np.linalg.solve(constant, rhs)
            rows.append({"algorithm": algorithm, "mode": mode,
                         "extra_v": d_v, "extra_settles": d_n,
                         "extra_v_if_const": d_v2, "extra_const_s": d_c})
    return pd.DataFrame(rows)


def _print(frame: pd.DataFrame, markdown: bool, floatfmt: str) -> None:
    if markdown:
        cells = [[format(v, floatfmt) if isinstance(v, float) else str(v) for v in row]
                 for row in frame.itertuples(index=False)]
        lines = [list(map(str, frame.columns)), ["---"] * len(frame.columns), *cells]
        print("".join("| " + " | ".join(row) + " |\n" for row in lines), end="")
    else:
        print(frame.to_string(index=False, float_format=lambda v: format(v, floatfmt)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="a benchmark --save-paths output folder")
    parser.add_argument("--hypothesis", choices=sorted(HYPOTHESES),
                        help="re-time every path after this transform")
    parser.add_argument("--markdown", action="store_true", help="print markdown tables")
    args = parser.parse_args(argv)
    for name in ("results.csv", "paths.jsonl"):
        if not (args.run_dir / name).is_file():
            print(f"error: {args.run_dir / name} not found; expected the output of "
                  "`aligntune benchmark --out DIR --save-paths`", file=sys.stderr)
            return 2
    cells = per_cell(args.run_dir, args.hypothesis)
    if args.hypothesis:
        print(f"hypothesis: {args.hypothesis} ({HYPOTHESES[args.hypothesis].__doc__})\n")
    print("Per cell: ours vs paper (Table 3, a.u.), the gap, our travel and steps")
    _print(cells, args.markdown, ".2f")
    within = (cells["gap_pct"].abs() <= 10.0).sum()
    print(f"\ncells within 10 % of the paper: {within} / {len(cells)}")
    print("\nThe gap solved at both speeds (extra volts + extra settles, or + constant s)")
    _print(decompose(cells), args.markdown, ".1f")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
