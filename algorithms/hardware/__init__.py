"""Real instruments: a validated bench file and a VISA :class:`~algorithms.stage.Stage`.

Importing this package needs only pydantic and pyyaml; :mod:`pyvisa` (the
``aligntune[hardware]`` extra) is imported when a :class:`VisaStage` is opened,
so a controller-only install imports ``algorithms`` without it; PIPython (same
extra) is imported when a :class:`GcsStage` (``driver: gcs``) is opened.
"""

from __future__ import annotations

from algorithms.hardware.bench import (
    AxisConfig,
    BenchConfig,
    GcsPiezoConfig,
    MeterConfig,
    PiezoConfig,
    read_bench,
)
from algorithms.hardware.gcs_stage import GcsStage
from algorithms.hardware.plan import check_plan, open_bench_stage, plan_first_moves, run_on_bench
from algorithms.hardware.visa_stage import VisaStage

__all__ = [
    "AxisConfig",
    "BenchConfig",
    "GcsPiezoConfig",
    "GcsStage",
    "MeterConfig",
    "PiezoConfig",
    "VisaStage",
    "check_plan",
    "open_bench_stage",
    "plan_first_moves",
    "read_bench",
    "run_on_bench",
]
