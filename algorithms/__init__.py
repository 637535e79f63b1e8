"""What runs on the controller: the Stage protocol, the aligners, config loading.

This package imports numpy, scipy, torch, botorch and pydantic only, so a
production controller can run an exported config without the tuning stack.
Aligner modules load lazily by name (:data:`algorithms.base.ALIGNER_MODULES`):
``import algorithms`` and running a gradient or fit config never import torch.
"""

from __future__ import annotations

from algorithms.base import (
    ALIGNER_MODULES,
    REGISTRY,
    Aligner,
    AlignerParams,
    make_aligner,
    register,
)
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
    "ALIGNER_MODULES",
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
