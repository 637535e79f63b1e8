"""``aligntune tune``'s defaults: the production study (constants only, cheap to import).

The :class:`~tuner.optimize.config.StudyConfig` model's own defaults are the
paper-faithful study (score objective, noiseless card, one seed, the bundled
scans); the CLI's flags and ``build_study_config(..., production=True)`` start
from these instead.
"""

from __future__ import annotations

#: Meter noise: 1 % relative plus a 1 nW floor (the bundled scans' dark readings
#: are 0.2-0.9 nW, the generated world's dark floor 0.5-2 nW).
DEFAULT_TUNE_NOISE = (0.01, 1e-9)
#: Runs per scenario under noise (every aligner: noise makes deterministic ones vary).
DEFAULT_TUNE_SEEDS = 2
#: Generated families held out whole from the default tuning suite.
DEFAULT_HOLDOUT_FAMILIES = 2
#: The objective: expected seconds per die (a wafer study has its own).
DEFAULT_TUNE_OBJECTIVE = "expected_s"
