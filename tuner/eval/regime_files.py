"""A user's own operating regime as a small versioned YAML file.

The file holds the constants of the timing model (Eq. 2-3, :mod:`algorithms.motion`)
measured on one bench, and where they came from::

    schema_version: 1
    name: my-prober               # what results, MLflow and exports call the regime
    slew_v_per_s: 800.0           # effective slew rate of the piezo drive (V/s)
    settle_s: 0.02                # settling time after each move (s)
    hysteresis: reset             # reset, compensated or approach
    margin_v: 0.0                 # approach margin (V; approach only)
    seconds_per_au: 0.5431        # the a.u. conversion (default: the paper's)
    source: "aligntune calibrate --bench docs/benches/emulator.yaml"
    calibration: {...}            # optional: the fit that produced the constants

It is read with :func:`algorithms.yaml_files.read_text` and ``parse_yaml`` (a size
cap, no binary file, no alias bomb) and validated strictly with pydantic: an
unknown key, a wrong type or a value out of range raises
:class:`~tuner.errors.RegimeFileError` naming the field and the value. Anywhere a
regime name is taken (``--regime``, ``--regimes``), a path ending in ``.yaml`` or
``.yml`` names such a file; :func:`tuner.eval.regimes.get_regime` reads it.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from algorithms.base import validation_message
from algorithms.files import atomic_write_text
from tuner.errors import RegimeFileError

#: Version of the regime-file layout this code reads and writes.
REGIME_SCHEMA_VERSION = 1
#: File name endings that make a regime argument a file rather than a name.
REGIME_FILE_SUFFIXES: tuple[str, ...] = (".yaml", ".yml")


class RegimeFile(BaseModel):
    """The validated content of a regime file (see the module docstring).

    Attributes:
        schema_version: layout version (<= :data:`REGIME_SCHEMA_VERSION`).
        name: the regime's name in results, MLflow and exports; not a built-in name.
        slew_v_per_s: effective slew rate in V/s (> 0).
        settle_s: settling time per move in s (>= 0).
        hysteresis: ``reset``, ``compensated`` or ``approach``.
        margin_v: approach margin in V (0-120; ``approach`` only).
        seconds_per_au: seconds per a.u. of alignment time (default: the paper's).
        source: free text saying where the constants came from.
        calibration: optional free mapping (the fit, its intervals, the bench).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = Field(REGIME_SCHEMA_VERSION, ge=1, le=REGIME_SCHEMA_VERSION)
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
    slew_v_per_s: float = Field(gt=0.0, le=1e7, allow_inf_nan=False)
    settle_s: float = Field(ge=0.0, le=60.0, allow_inf_nan=False)
    hysteresis: Literal["reset", "compensated", "approach"]
    margin_v: float = Field(0.0, ge=0.0, le=120.0, allow_inf_nan=False)
    seconds_per_au: float | None = Field(None, gt=0.0, le=1e6, allow_inf_nan=False)
    source: str | None = None
    calibration: dict[str, Any] | None = None


def is_regime_file(name: str) -> bool:
    """True when a regime argument names a file (ends in ``.yaml`` or ``.yml``)."""
    return str(name).lower().endswith(REGIME_FILE_SUFFIXES)


def parse_regime_file(data: object, source: str = "<regime>") -> RegimeFile:
    """Validate a loaded YAML document as a regime file.

    Raises:
        RegimeFileError: not a mapping, or a field fails validation (named with its value).
    """
    if not isinstance(data, dict):
        raise RegimeFileError(
            f"{source}: expected a regime mapping with keys name, slew_v_per_s, settle_s, "
            f"hysteresis; got {type(data).__name__}"
        )
    version = data.get("schema_version", REGIME_SCHEMA_VERSION)
    if (
        isinstance(version, int)
        and not isinstance(version, bool)
        and version > REGIME_SCHEMA_VERSION
    ):
        raise RegimeFileError(
            f"{source}: schema_version {version} is newer than this aligntune understands "
            f"({REGIME_SCHEMA_VERSION}); upgrade aligntune to load it"
        )
    try:
        return RegimeFile.model_validate(data)
    except ValidationError as error:
        raise RegimeFileError(f"{source}: {validation_message(error)}") from None


def read_regime_file(path: str | os.PathLike[str]) -> RegimeFile:
    """Read and validate the regime file at ``path`` (cached while the file is unchanged).

    Raises:
        RegimeFileError: unreadable file, invalid YAML or invalid content.
    """
    path = Path(path)
    try:
        stat = path.stat()
    except OSError as exc:
        raise RegimeFileError(
            f"cannot read regime file {str(path)!r}: {exc.strerror or exc}; expected a "
            "regime YAML (aligntune calibrate writes one)"
        ) from None
    return _read_cached(str(path.resolve()), stat.st_mtime_ns, stat.st_size, str(path))


@lru_cache(maxsize=64)
def _read_cached(resolved: str, mtime_ns: int, size: int, shown: str) -> RegimeFile:
    from algorithms.yaml_files import parse_yaml, read_text

    # The guarded reader: a size cap, no binary file, no alias bomb, no deep nesting.
    try:
        text = read_text(resolved, "regime file", RegimeFileError)
    except RegimeFileError as exc:  # name the file as the user gave it
        raise RegimeFileError(str(exc).replace(repr(resolved), repr(shown))) from None
    return parse_regime_file(parse_yaml(text, shown, RegimeFileError), shown)


def regime_file_text(regime: RegimeFile) -> str:
    """The YAML text of a regime file (keys in the documented order; None left out)."""
    payload = {k: v for k, v in regime.model_dump(mode="json").items() if v is not None}
    return yaml.safe_dump(payload, sort_keys=False, allow_unicode=True)


def write_regime_file(path: str | os.PathLike[str], regime: RegimeFile) -> Path:
    """Write ``regime`` to ``path`` atomically (a crash leaves no half-written file)."""
    return atomic_write_text(path, regime_file_text(regime))
