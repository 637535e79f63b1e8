"""What runs on the controller: the Stage protocol, the aligners, config loading.

This package imports numpy, scipy, torch, botorch and pydantic only, so a
production controller can run an exported config without the tuning stack.
"""

from __future__ import annotations

from algorithms.base import REGISTRY, Aligner, AlignerParams, make_aligner, register
from algorithms.config import (
    SCHEMA_VERSION,
    ConfigFile,
    dump_config,
    load_config,
    read_config,
    write_config,
)
from algorithms.errors import (
    AlignmentError,
    AligntuneError,
    ConfigError,
    StageFaultError,
    StageLimitError,
)
from algorithms.stage import Observation, Stage, Trace, TracingStage

__all__ = [
    "REGISTRY",
    "SCHEMA_VERSION",
    "ConfigFile",
    "dump_config",
    "load_config",
    "read_config",
    "write_config",
    "Aligner",
    "AlignerParams",
    "AlignmentError",
    "AligntuneError",
    "ConfigError",
    "Observation",
    "Stage",
    "StageFaultError",
    "StageLimitError",
    "Trace",
    "TracingStage",
    "make_aligner",
    "register",
]

# Importing the aligner modules registers them, in the paper's order.
from algorithms import bayesian, cross, gradient, raster  # noqa: E402,F401

# Beyond the paper, registered after the paper's seven.
from algorithms import cost_aware_bo, peak_fit  # noqa: E402,F401
from algorithms import robust_fit  # noqa: E402,F401

# The fiber-array aligners (stage_kind = "array"), after the paper's seven.
from algorithms import array_aligners, array_bo  # noqa: E402,F401
