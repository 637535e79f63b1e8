"""Fixtures shared by the tuner tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tuner.sim.scans import bundled_scans_dir


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A user-style scans folder of three bundled scans (27 scenarios: quick studies)."""
    folder = tmp_path_factory.mktemp("scans")
    for name in ("scan_01", "scan_04", "scan_07"):
        (folder / f"{name}.csv").write_bytes((bundled_scans_dir() / f"{name}.csv").read_bytes())
    return folder
