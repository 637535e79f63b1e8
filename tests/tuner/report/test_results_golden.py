"""Byte-for-byte guard of the paper benchmark's ``results.csv`` and ``paths.jsonl``.

``aligntune benchmark --compute excluded`` is deterministic, so the five cheap
paper aligners (Ref-Coarse, Ref-Coarse+Fine, Cross, Var-Grad, Fix-Grad) on the
72 bundled scenarios under the four paper regimes write the same files on every
machine. The golden copies (gzip, ``tests/tuner/report/golden/``) were written
by the code before the run-and-judge kernel (``tuner/eval/runs.py``) replaced
the three scoring paths; the test proves the refactor changed nothing.

Columns appended later on purpose (never renamed or reordered: the DESIGN
contract) are allowed: every golden column must come first, in order, with
exactly the golden text in every cell; the extra columns are checked by their
own tests. When a change moves the paper aligners' paths on purpose (say so in
the commit), regenerate from the repository root with::

    PYTHONPATH=. .venv/bin/python tests/tuner/report/test_results_golden.py

Numbers are compared to 1e-9 relative, not by their text: the last digit of a
float moves with the CPU's SIMD level (numpy's AVX-512 and AVX2 kernels sum in a
different order), and the golden copies must hold on every machine CI may get.
Every other cell (names, steps, flags, verdicts) must match exactly, except on a
few runs (``MAX_TIE_RUNS``) where such a last bit broke a tie the other way: a
cell clipped to the measured peak ties with its neighbour on one CPU and not on
another, and the run ends a volt away on the same plateau. Such a run must end
on the same power (``final_power_w``, ``measured_power_w`` and ``accuracy`` within
the float tolerance) with the same success and error. Between the AVX-512 machine
that wrote the golden copies and an AVX2 one, 120 of the 1440 runs differed so,
all on the plateaus of four scans (scan_01, 02, 05, 07), 48 of them by a few steps.

The Bayesian aligners are left out: tens of seconds a run (their Tables 2, 4 and
5 figures are guarded by ``test_paper_golden.py`` on a subset).
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import math
from pathlib import Path

import pytest

GOLDEN_DIR = Path(__file__).with_name("golden")
GOLDEN_RESULTS = GOLDEN_DIR / "paper_results.csv.gz"
GOLDEN_PATHS = GOLDEN_DIR / "paper_paths.jsonl.gz"
ALGORITHMS = "ref_coarse,ref_coarse_fine,cross,var_grad,fix_grad"


def run_paper_benchmark(out_dir: Path) -> None:
    """``aligntune benchmark`` of the cheap paper aligners, compute excluded, into ``out_dir``."""
    from tuner.cli.main import main

    status = main([
        "benchmark", "--algorithms", ALGORITHMS, "--compute", "excluded", "--jobs", "1",
        "--no-tracking", "--quiet", "--save-paths", "--out", str(out_dir),
    ])
    assert status == 0


def _read_gzip_text(path: Path) -> str:
    return gzip.decompress(path.read_bytes()).decode()


def _write_gzip_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(text.encode(), mtime=0))


def _rows(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text)))


#: Runs (of 1440) whose path may differ by a tie-break on another CPU (120 measured, see above).
MAX_TIE_RUNS = 144
#: Cells a tie-broken run must keep: the same run, ending on the same power with the same outcome.
TIE_KEPT_COLUMNS = ("algorithm", "regime", "scenario_id", "seed", "final_power_w",
                    "measured_power_w", "max_power_w", "accuracy", "success", "error")
#: Relative tolerance of a float cell: a few ulps of reordered sums, far below any change of path.
FLOAT_REL_TOL = 1e-9


def _as_float(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def _cells_match(mine: str, theirs: str) -> bool:
    """Exact text, or two floats within ``FLOAT_REL_TOL`` (integers and names stay exact)."""
    if mine == theirs:
        return True
    a, b = _as_float(mine), _as_float(theirs)
    if a is None or b is None or "." not in mine + theirs and "e" not in (mine + theirs).lower():
        return False
    return math.isclose(a, b, rel_tol=FLOAT_REL_TOL, abs_tol=0.0)


def _json_match(mine: object, theirs: object) -> bool:
    """Same JSON structure; floats within ``FLOAT_REL_TOL``, everything else equal."""
    if isinstance(mine, float) and isinstance(theirs, float):
        return math.isclose(mine, theirs, rel_tol=FLOAT_REL_TOL, abs_tol=0.0)
    if isinstance(mine, dict) and isinstance(theirs, dict):
        return mine.keys() == theirs.keys() and all(_json_match(mine[k], theirs[k]) for k in mine)
    if isinstance(mine, list) and isinstance(theirs, list):
        return len(mine) == len(theirs) and all(map(_json_match, mine, theirs))
    return type(mine) is type(theirs) and mine == theirs


def test_cells_match_floats_to_a_few_ulps_but_names_and_integers_exactly() -> None:
    assert _cells_match("4.0610733059999996e-05", "4.061073306000005e-05")
    assert not _cells_match("4.0610733e-05", "4.0610734e-05")
    assert not _cells_match("12", "13") and not _cells_match("ok", "suspect")
    assert _json_match({"x": [1.0, 2]}, {"x": [1.0 + 1e-15, 2]})
    assert not _json_match({"x": [1.0, 2]}, {"x": [1.0, 3]})
    assert not _json_match({"x": 1.0}, {"y": 1.0})


@pytest.mark.slow
def test_paper_results_csv_and_paths_match_the_golden_copies(tmp_path: Path) -> None:
    run_paper_benchmark(tmp_path)
    golden = _rows(_read_gzip_text(GOLDEN_RESULTS))
    ours = _rows((tmp_path / "results.csv").read_text())
    width = len(golden[0])
    assert ours[0][:width] == golden[0], "a golden column was renamed or moved"
    assert len(ours) == len(golden)
    tied = []
    for line, (mine, theirs) in enumerate(zip(ours, golden), start=1):
        diff = [
            (golden[0][i], a, b) for i, (a, b) in enumerate(zip(mine[:width], theirs))
            if not _cells_match(a, b)
        ]
        if diff:
            _assert_a_tie_break(golden[0], mine, theirs, line, diff)
            tied.append(line)
    assert len(tied) <= MAX_TIE_RUNS, f"{len(tied)} runs of results.csv differ: lines {tied}"
    our_paths = (tmp_path / "paths.jsonl").read_text().splitlines()
    golden_paths = _read_gzip_text(GOLDEN_PATHS).splitlines()
    assert len(our_paths) == len(golden_paths)
    moved = [
        line for line, (mine, theirs) in enumerate(zip(our_paths, golden_paths), start=1)
        if not _json_match(json.loads(mine), json.loads(theirs))
    ]
    assert len(moved) <= len(tied), f"paths.jsonl lines {moved} differ; results.csv lines {tied}"


def _assert_a_tie_break(
    header: list[str], mine: list[str], theirs: list[str], line: int, diff: list,
) -> None:
    """A differing run is only a tie-break: every cell of ``TIE_KEPT_COLUMNS`` matches."""
    column = {name: i for i, name in enumerate(header)}
    for key in TIE_KEPT_COLUMNS:
        assert _cells_match(mine[column[key]], theirs[column[key]]), (
            f"results.csv line {line}: {key} differs (column, ours, golden): {diff}")


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        run_paper_benchmark(Path(tmp))
        _write_gzip_text(GOLDEN_RESULTS, (Path(tmp) / "results.csv").read_text())
        _write_gzip_text(GOLDEN_PATHS, (Path(tmp) / "paths.jsonl").read_text())
    print(f"wrote {GOLDEN_RESULTS} and {GOLDEN_PATHS}")
