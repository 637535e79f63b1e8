"""Exported aligner configs: a versioned YAML file -> a ready :class:`Aligner`.

A config file is what the tuner hands to a production controller::

    # aligntune aligner config (schema 1); load with algorithms.load_config(path)
    schema_version: 1
    algorithm: fix_grad
    regime: HS-H
    params:            # every parameter of the aligner's Params model
      initial_step_v: 4.0
      ...
    provenance:        # free mapping: study, trial, scores, versions, ...
      study: fix_grad-HS-H

The file is read with :func:`algorithms.yaml_files.parse_yaml` (``SafeLoader``,
guarded) and checked strictly: unknown or missing keys, wrong types (a string
where a number is expected is an error, not a coercion), out-of-range values
and a newer ``schema_version`` raise :class:`~algorithms.errors.ConfigError`
naming the field and the value.
Floats are written with ``repr`` precision, so dump -> load round-trips exactly.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from algorithms.base import REGISTRY, Aligner, AlignerParams
from algorithms.errors import ConfigError
from algorithms.files import atomic_write_text
from algorithms.yaml_files import parse_yaml, read_text, yaml_problem  # noqa: F401 (re-exported)

#: Version of the file layout this code writes and the newest it reads.
SCHEMA_VERSION = 1

REQUIRED_KEYS = ("schema_version", "algorithm", "params")
OPTIONAL_KEYS = ("regime", "provenance")
#: Top-level keys in the order they are written.
TOP_LEVEL_KEYS = ("schema_version", "algorithm", "regime", "params", "provenance")

_HEADER = (
    f"# aligntune aligner config (schema {SCHEMA_VERSION}); "
    "load with algorithms.load_config(path)\n"
)

#: pydantic error type -> what the field expected, in the user's words.
_EXPECTED = {
    "float_type": "expected a number",
    "float_parsing": "expected a number",
    "finite_number": "expected a finite number",
    "int_type": "expected an integer",
    "int_parsing": "expected an integer",
    "int_from_float": "expected an integer",
    "bool_type": "expected true or false",
    "bool_parsing": "expected true or false",
    "string_type": "expected a string",
    "tuple_type": "expected a list",
    "list_type": "expected a list",
}


class ConfigFile(BaseModel):
    """The content of one exported config file.

    Attributes:
        schema_version: file layout version (<= :data:`SCHEMA_VERSION`).
        algorithm: registry name of the aligner (e.g. ``"fix_grad"``).
        regime: the hardware regime the params were tuned for (``"HS-H"``), or None.
        params: every parameter of the aligner, as ``Params.model_dump(mode="json")``.
        provenance: where the params come from (study, trial, scores, versions).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = Field(SCHEMA_VERSION, ge=1, le=SCHEMA_VERSION)
    algorithm: str
    regime: str | None = None
    params: dict[str, Any]
    provenance: dict[str, Any] = Field(default_factory=dict)

    def aligner_params(self) -> AlignerParams:
        """The validated, frozen ``Params`` of the aligner."""
        return _validate_params(self.algorithm, self.params, "params")

    def make_aligner(self) -> Aligner:
        """The ready aligner these params describe."""
        return REGISTRY[self.algorithm](self.aligner_params())


# --- writing ------------------------------------------------------------------


def plain(value: Any, finite: bool = False) -> Any:
    """``value`` as plain YAML/JSON types (dict, list, str, int, float, bool, None).

    NumPy scalars become the Python number they hold; anything else unknown its ``str``.

    Args:
        value: any value (nested mappings and sequences are converted throughout).
        finite: also turn NaN and infinite floats into None (JSON has no NaN).
    """
    if isinstance(value, np.generic):  # numpy scalars (np.float64 is also a float)
        value = value.item()
    if isinstance(value, float) and finite and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Mapping):
        return {str(k): plain(v, finite) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        items = sorted(value, key=str) if isinstance(value, (set, frozenset)) else value
        return [plain(v, finite) for v in items]
    if hasattr(value, "item"):  # 0-d arrays and tensors
        return plain(value.item(), finite)
    return str(value)


def _resolve(
    aligner_or_name: Aligner | str, params: AlignerParams | Mapping[str, Any] | None
) -> tuple[str, AlignerParams]:
    """The aligner name and its full validated params (defaults filled)."""
    if isinstance(aligner_or_name, Aligner):
        name = aligner_or_name.name
        params = aligner_or_name.params if params is None else params
    elif isinstance(aligner_or_name, str):
        name = aligner_or_name
    else:
        raise ConfigError(
            f"aligner={aligner_or_name!r}: expected an Aligner or a registered name"
        )
    cls = REGISTRY[name]
    if isinstance(params, cls.Params):
        return name, params
    if params is not None and not isinstance(params, Mapping):
        raise ConfigError(
            f"params={params!r}: expected {cls.Params.__name__} or a mapping for {name}"
        )
    return name, cls(params).params


def build_config(
    aligner_or_name: Aligner | str,
    params: AlignerParams | Mapping[str, Any] | None = None,
    regime: str | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> ConfigFile:
    """The :class:`ConfigFile` for an aligner (``params`` over its defaults)."""
    name, full = _resolve(aligner_or_name, params)
    if regime is not None and not isinstance(regime, str):
        raise ConfigError(f"regime={regime!r}: expected a regime name such as 'HS-H'")
    return ConfigFile(
        schema_version=SCHEMA_VERSION,
        algorithm=name,
        regime=regime,
        params=full.model_dump(mode="json"),
        provenance=plain(dict(provenance or {})),
    )


def config_text(config: ConfigFile) -> str:
    """The YAML text of ``config`` (key order fixed, floats exact)."""
    document = {key: getattr(config, key) for key in TOP_LEVEL_KEYS}
    body = yaml.safe_dump(
        document, sort_keys=False, default_flow_style=False, allow_unicode=True, width=100
    )
    return _HEADER + body


def dump_config(
    aligner_or_name: Aligner | str,
    params: AlignerParams | Mapping[str, Any] | None = None,
    regime: str | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> str:
    """The YAML text of an exported config.

    Args:
        aligner_or_name: an aligner (its params are used when ``params`` is None)
            or a registered name.
        params: the aligner's ``Params`` or a mapping over its defaults.
        regime: the regime the params were tuned for.
        provenance: free mapping (converted to plain YAML types).

    Returns:
        The file text; :func:`parse_config` of it gives the same config back.

    Raises:
        ConfigError: unknown aligner or invalid params.
    """
    return config_text(build_config(aligner_or_name, params, regime, provenance))


def write_config(
    path: str | os.PathLike[str],
    aligner_or_name: Aligner | str,
    params: AlignerParams | Mapping[str, Any] | None = None,
    regime: str | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> Path:
    """Write :func:`dump_config` to ``path`` atomically (temp file + ``os.replace``).

    Returns:
        The written path.
    """
    path = Path(path)
    atomic_write_text(path, dump_config(aligner_or_name, params, regime, provenance))
    return path


# --- reading ------------------------------------------------------------------


def _expected(item: Mapping[str, Any]) -> str:
    kind = item["type"]
    if kind in _EXPECTED:
        return _EXPECTED[kind]
    if kind == "literal_error":
        return f"expected one of {item['ctx']['expected']}"
    message = str(item["msg"])
    for prefix in ("Input should be ", "Value error, "):
        if message.startswith(prefix):
            message = message[len(prefix):]
            if prefix == "Value error, ":
                return message
            article = "a value " if message.startswith(("greater", "less")) else ""
            return f"expected {article}{message}"
    return message


def _params_message(algorithm: str, error: ValidationError, where: str) -> str:
    parts = []
    for item in error.errors():
        loc = ".".join(str(p) for p in item["loc"])
        if loc:
            parts.append(f"{where}.{loc}={item.get('input')!r}: {_expected(item)}")
        else:  # a model validator: the message names the fields already
            parts.append(f"{where} of {algorithm}: {_expected(item)}")
    return "; ".join(parts)


def _tuples(value: Any) -> Any:
    """YAML lists as tuples, so strict validation accepts them for tuple fields."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _validate_params(algorithm: str, params: Any, where: str) -> AlignerParams:
    """Strictly validate the full parameter mapping of ``algorithm``."""
    cls = REGISTRY[algorithm]
    fields = list(cls.Params.model_fields)
    if not isinstance(params, Mapping):
        raise ConfigError(
            f"{where}={params!r}: expected a mapping of {algorithm}'s parameters"
        )
    unknown = [str(k) for k in params if k not in fields]
    if unknown:
        raise ConfigError(
            f"{where}.{unknown[0]}: unknown parameter of {algorithm}; "
            f"expected one of {', '.join(fields)}"
        )
    missing = [f for f in fields if f not in params]
    if missing:
        raise ConfigError(
            f"{where}: missing {algorithm} parameter(s) {', '.join(missing)}; "
            "an exported config lists every parameter"
        )
    try:
        return cls.Params.model_validate({k: _tuples(v) for k, v in params.items()}, strict=True)
    except ValidationError as error:
        raise ConfigError(_params_message(algorithm, error, where)) from None


def _check_keys(data: Mapping[Any, Any], source: str) -> None:
    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise ConfigError(
                f"{source}: unknown key {key!r}; expected keys {', '.join(TOP_LEVEL_KEYS)}"
            )
    for key in REQUIRED_KEYS:
        if key not in data:
            raise ConfigError(f"{source}: missing key {key!r}")


def _check_version(version: Any, source: str) -> int:
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ConfigError(f"{source}: schema_version={version!r}: expected an integer >= 1")
    if version > SCHEMA_VERSION:
        raise ConfigError(
            f"{source}: schema_version {version} is newer than this aligntune "
            f"understands ({SCHEMA_VERSION}); upgrade aligntune to load it"
        )
    return version


def _check_algorithm(algorithm: Any, source: str) -> str:
    if not isinstance(algorithm, str) or algorithm not in list(REGISTRY):
        raise ConfigError(
            f"{source}: algorithm={algorithm!r}: unknown aligner; "
            f"expected one of {', '.join(REGISTRY)}"
        )
    return algorithm


#: Parameters added after configs were first exported, with the value an exported config
#: that lacks them ran with (so an old export keeps its path, not the new default's):
#: the seed cross's sweep orders came with the paper's set order (docs/benchmark/fidelity.md).
LEGACY_PARAM_VALUES: dict[str, Any] = {"seed_x_order": "listed", "seed_y_order": "listed"}


def _with_legacy_values(algorithm: str, params: Any) -> Any:
    """``params`` with :data:`LEGACY_PARAM_VALUES` filled in where the aligner has them."""
    if not isinstance(params, Mapping):
        return params
    fields = REGISTRY[algorithm].Params.model_fields
    legacy = {k: v for k, v in LEGACY_PARAM_VALUES.items() if k in fields and k not in params}
    return {**params, **legacy} if legacy else params


def config_from_mapping(data: Any, source: str = "<config>") -> ConfigFile:
    """Validate a loaded YAML document and return its :class:`ConfigFile`.

    Raises:
        ConfigError: not a mapping, unknown or missing key, newer schema,
            unknown aligner, or an invalid parameter (each named with its value).
    """
    if data is None:
        raise ConfigError(f"{source}: the file is empty; expected an aligntune config mapping")
    if not isinstance(data, Mapping):
        raise ConfigError(
            f"{source}: expected a mapping with keys {', '.join(TOP_LEVEL_KEYS)}, "
            f"got {type(data).__name__}"
        )
    _check_keys(data, source)
    version = _check_version(data["schema_version"], source)
    algorithm = _check_algorithm(data["algorithm"], source)
    regime = data.get("regime")
    if regime is not None and not isinstance(regime, str):
        raise ConfigError(f"{source}: regime={regime!r}: expected a regime name such as 'HS-H'")
    provenance = data.get("provenance") or {}
    if not isinstance(provenance, Mapping):
        raise ConfigError(f"{source}: provenance={provenance!r}: expected a mapping")
    params = _validate_params(
        algorithm, _with_legacy_values(algorithm, data["params"]), f"{source}: params"
    )
    return ConfigFile(
        schema_version=version,
        algorithm=algorithm,
        regime=regime,
        params=params.model_dump(mode="json"),
        provenance=dict(provenance),
    )


def check_overrides(algorithm: str, overrides: Mapping[str, Any], where: str) -> AlignerParams:
    """Strictly validate parameter overrides of ``algorithm`` over its defaults.

    The same rules as an exported config (:func:`config_from_mapping`): no string
    for a number, no unknown name.

    Raises:
        ConfigError: an unknown aligner or parameter, or a bad value (named).
    """
    defaults = REGISTRY[algorithm].Params().model_dump()
    return _validate_params(algorithm, {**defaults, **dict(overrides)}, where)


def parse_config(text: str, source: str = "<string>") -> ConfigFile:
    """Parse config YAML text (:func:`algorithms.yaml_files.parse_yaml`) into a :class:`ConfigFile`.

    Raises:
        ConfigError: invalid YAML or an invalid config (see :func:`config_from_mapping`).
    """
    return config_from_mapping(parse_yaml(text, source), source)


def read_config(path: str | os.PathLike[str]) -> ConfigFile:
    """Read and validate the config file at ``path``.

    Raises:
        ConfigError: unreadable file, invalid YAML or an invalid config.
    """
    path = Path(path)
    return parse_config(read_text(path, "config"), str(path))


def load_config(path: str | os.PathLike[str]) -> Aligner:
    """The ready aligner of the config file at ``path``.

    Raises:
        ConfigError: see :func:`read_config`.
    """
    return read_config(path).make_aligner()

