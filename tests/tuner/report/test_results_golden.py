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

The Bayesian aligners are left out: tens of seconds a run (their Tables 2, 4 and
5 figures are guarded by ``test_paper_golden.py`` on a subset).
"""

from __future__ import annotations

import csv
import gzip
import io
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


@pytest.mark.slow
def test_paper_results_csv_and_paths_match_the_golden_copies(tmp_path: Path) -> None:
    run_paper_benchmark(tmp_path)
    golden = _rows(_read_gzip_text(GOLDEN_RESULTS))
    ours = _rows((tmp_path / "results.csv").read_text())
    width = len(golden[0])
    assert ours[0][:width] == golden[0], "a golden column was renamed or moved"
    assert len(ours) == len(golden)
    for line, (mine, theirs) in enumerate(zip(ours, golden), start=1):
        assert mine[:width] == theirs, f"results.csv line {line} differs"
    if len(ours[0]) == width:  # no column appended: the whole file, byte for byte
        assert (tmp_path / "results.csv").read_text() == _read_gzip_text(GOLDEN_RESULTS)
    assert (tmp_path / "paths.jsonl").read_text() == _read_gzip_text(GOLDEN_PATHS)


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        run_paper_benchmark(Path(tmp))
        _write_gzip_text(GOLDEN_RESULTS, (Path(tmp) / "results.csv").read_text())
        _write_gzip_text(GOLDEN_PATHS, (Path(tmp) / "paths.jsonl").read_text())
    print(f"wrote {GOLDEN_RESULTS} and {GOLDEN_PATHS}")
