"""One guarded way to read a small YAML file (configs, bench files, physics, worlds) into a model.

Every file aligntune reads as YAML goes through :func:`read_yaml` (or
:func:`read_text` + :func:`parse_yaml`), which:

* reads at most :data:`MAX_YAML_BYTES`, refuses a binary file (NUL bytes, not
  UTF-8) and names the file and the reason when it cannot be read;
* parses with PyYAML's ``SafeLoader`` only (no Python tags), and refuses a
  document that expands to more than :data:`MAX_YAML_NODES` nodes through its
  aliases (a "billion laughs" bomb is a few lines that expand to 10**9 nodes) or
  nests too deeply;
* reports a syntax error as ``"<file>: not valid YAML at line L, column C: problem"``.

:func:`validate_model` turns a pydantic error into one line naming each field
and value. Each failure raises the caller's error type (default
:class:`~algorithms.errors.ConfigError`), so the CLI prints one line.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from algorithms.base import validation_message
from algorithms.errors import ConfigError

#: The largest YAML file read (bytes): configs and bench files are a few kB.
MAX_YAML_BYTES = 1_000_000
#: The most nodes a document may hold once its aliases are expanded.
MAX_YAML_NODES = 100_000
#: What a syntax error says after the source, by default.
INVALID_YAML = "{source}: not valid YAML{problem}"

Model = TypeVar("Model", bound=BaseModel)


def yaml_problem(exc: yaml.YAMLError) -> str:
    """Where and what a YAML error is: ``" at line L, column C: problem"`` (1-based).

    The location is left out when PyYAML gives none; the problem falls back to
    the first line of the message.
    """
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    lines = str(exc).strip().splitlines()
    problem = getattr(exc, "problem", None) or (lines[0] if lines else type(exc).__name__)
    return f"{where}: {problem}"


def read_text(
    path: str | os.PathLike[str], what: str = "YAML file", error: type[Exception] = ConfigError
) -> str:
    """The UTF-8 text of the small file at ``path``.

    Args:
        path: the file.
        what: what the file is, for messages (``"config"``, ``"bench file"``).
        error: the exception type raised.

    Raises:
        error: unreadable, larger than :data:`MAX_YAML_BYTES`, binary or not UTF-8.
    """
    name = str(path)
    try:
        with open(path, "rb") as handle:
            raw = handle.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise error(
            f"cannot read {what} {name!r}: {exc.strerror or exc}; expected a YAML file"
        ) from None
    if len(raw) > MAX_YAML_BYTES:
        raise error(
            f"cannot read {what} {name!r}: larger than {MAX_YAML_BYTES} bytes; "
            "expected a small YAML file"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(
            f"cannot read {what} {name!r}: not UTF-8 text ({exc.reason}), a binary file?; "
            "expected a YAML file"
        ) from None
    if "\x00" in text:
        raise error(f"cannot read {what} {name!r}: a binary file (NUL bytes); expected a YAML file")
    return text


def _expanded_nodes(node: yaml.Node, sizes: dict[int, int]) -> int:
    """Nodes under ``node`` with every alias expanded (each shared node counted once per use)."""
    known = sizes.get(id(node))
    if known is not None:
        return known
    if isinstance(node, yaml.MappingNode):
        children = [child for pair in node.value for child in pair]
    elif isinstance(node, yaml.SequenceNode):
        children = node.value
    else:
        children = []
    sizes[id(node)] = total = 1 + sum(_expanded_nodes(child, sizes) for child in children)
    return total


def parse_yaml(
    text: str,
    source: str = "<string>",
    error: type[Exception] = ConfigError,
    invalid: str = INVALID_YAML,
) -> Any:
    """The YAML document in ``text`` (safe tags only), guarded against alias bombs.

    Args:
        text: the document.
        source: where it comes from, for messages (a file name).
        error: the exception type raised.
        invalid: the message of a syntax error, with ``{source}`` and ``{problem}``.

    Returns:
        The plain Python value (None for an empty document).

    Raises:
        error: not valid YAML, a tag other than the safe ones, more than one
            document, too many nodes once aliases are expanded, or too deep.
    """
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        nodes = _expanded_nodes(node, {})
        if nodes > MAX_YAML_NODES:
            raise error(
                f"{source}: expands to {nodes} YAML nodes through its aliases; "
                f"expected at most {MAX_YAML_NODES}"
            )
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        raise error(invalid.format(source=source, problem=yaml_problem(exc))) from None
    except RecursionError:
        raise error(f"{source}: YAML nested too deeply; expected a plain document") from None
    finally:
        loader.dispose()


def read_yaml(
    path: str | os.PathLike[str], what: str = "YAML file", error: type[Exception] = ConfigError
) -> Any:
    """:func:`read_text` then :func:`parse_yaml` of the file at ``path``."""
    return parse_yaml(read_text(path, what, error), str(path), error)


def validate_model(
    model: type[Model],
    data: Any,
    source: str,
    error: type[Exception] = ConfigError,
    strict: bool = False,
) -> Model:
    """``model`` validated from ``data``; a failure is one line naming each field and value.

    Raises:
        error: ``data`` is not a mapping, or a field is missing, unknown or invalid.
    """
    if not isinstance(data, dict):
        raise error(
            f"{source}: expected a mapping of {model.__name__} fields, got {type(data).__name__}"
        )
    try:
        return model.model_validate(data, strict=strict)
    except ValidationError as exc:
        raise error(f"{source}: {validation_message(exc)}") from None


def read_model(
    path: str | os.PathLike[str],
    model: type[Model],
    what: str = "YAML file",
    error: type[Exception] = ConfigError,
    strict: bool = False,
) -> Model:
    """The ``model`` in the YAML file at ``path`` (:func:`read_yaml`, :func:`validate_model`)."""
    return validate_model(model, read_yaml(path, what, error), str(Path(path)), error, strict)
