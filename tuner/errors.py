"""Every exception the tuning harness raises on purpose, under one root.

:class:`TunerError` derives from :class:`algorithms.errors.AligntuneError`, so
the CLI (and any caller) catches one type and prints one line. Each message
names the bad value and what was expected. The controller-side errors
(``ConfigError``, ``StageLimitError``, ...) live in :mod:`algorithms.errors`.
"""

from __future__ import annotations

from algorithms.errors import AligntuneError, ConfigError


class TunerError(AligntuneError):
    """Root of the tuning harness's errors."""


class ScanFormatError(TunerError, ValueError):
    """A scan file that cannot be used; the message names file, line and value."""


class UnknownScenarioError(TunerError, LookupError):
    """A scenario id that is not in the suite."""


class StudyError(TunerError, ValueError):
    """A study that cannot be created, opened or run as asked."""


class TrackingError(TunerError):
    """The MLflow store is unreachable or malformed, or a logged value is invalid."""


class ExportError(TunerError, ValueError):
    """A study, trial or output file that cannot be exported as asked."""


class MissingStorageError(ExportError, StudyError):
    """A storage file asked to be opened (not created) that does not exist."""


class CliError(TunerError, ValueError):
    """A bad command-line value (or combination of values)."""


class UnknownRegimeError(TunerError, ValueError):
    """A regime name (or hysteresis strategy) that is not one of the known ones."""


class RegimeFileError(UnknownRegimeError):
    """A regime file that cannot be read or holds a bad value (named in the message)."""


class CalibrationError(TunerError, ValueError):
    """Timed moves that cannot give a regime (too few, one length, bad latencies)."""


class ClusterError(TunerError):
    """A Dask cluster that cannot be used: unreachable, without workers, or running other code."""


class GateError(ExportError):
    """The export gate refused a tuned config: it costs more seconds per die than the default."""


class PhysicsConfigError(ConfigError):
    """A physics model (name, file or values) that failed validation."""


class WorldError(AligntuneError, ValueError):
    """A bad world request (unknown family, bad size or seed, a clashing folder)."""


class RegistryError(TrackingError, ValueError):
    """A registered model, version or alias that is missing or badly named."""
