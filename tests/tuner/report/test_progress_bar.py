"""Progress bars are drawn on a terminal only: a redirected log gets no carriage-return frames."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from tuner.cli.main import main
from tuner.sim.scans import bundled_scans_dir


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture(scope="module")
def one_scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    scans = tmp_path_factory.mktemp("scans")
    (scans / "die7.csv").write_bytes((bundled_scans_dir() / "scan_07.csv").read_bytes())
    return scans


def _benchmark_stderr(stderr: io.StringIO, scans: Path, out: Path, monkeypatch) -> str:
    monkeypatch.setattr("sys.stderr", stderr)
    code = main([
        "benchmark", "--scans", str(scans), "--algorithms", "fix_grad", "--jobs", "1",
        "--out", str(out), "--compute", "fixed", "--no-tracking",
    ])
    assert code == 0
    return stderr.getvalue()


@pytest.mark.parametrize(("stderr_class", "drawn"), [(io.StringIO, False), (_Terminal, True)])
def test_the_benchmark_bar_is_drawn_only_on_a_terminal(
    one_scan: Path, tmp_path: Path, monkeypatch, stderr_class, drawn: bool
) -> None:
    err = _benchmark_stderr(stderr_class(), one_scan, tmp_path / "out", monkeypatch)
    assert ("\r" in err) is drawn
    assert ("benchmark:" in err) is drawn
