"""Exported configs: exact round trips for every aligner, and every rejection named."""

from __future__ import annotations

import re
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml

from algorithms.base import REGISTRY, Aligner, make_aligner
from algorithms.config import (
    SCHEMA_VERSION,
    ConfigFile,
    dump_config,
    load_config,
    parse_config,
    read_config,
    write_config,
)
from algorithms.errors import ConfigError

NAMES = sorted(REGISTRY)


def _tweak(value: Any, annotation: Any) -> list[Any]:
    """Candidate replacements for one parameter value (odd floats on purpose)."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, max(value - 1, 0)]
    if isinstance(value, float):
        return [value * (1 + 1 / 3 * 1e-3) + 1e-9, value * 0.9 + 0.1 / 3]
    if isinstance(value, tuple):
        return [tuple(v + 0.1 + 1 / 7 for v in value[:-1]) + value[-1:]]
    if typing.get_origin(annotation) is typing.Literal:
        return [c for c in typing.get_args(annotation) if c != value]
    return []


def modified_params(name: str) -> dict[str, Any]:
    """Every parameter of ``name`` moved off its default where the model allows it."""
    cls = REGISTRY[name]
    params = cls.Params().model_dump()
    for field, info in cls.Params.model_fields.items():
        for candidate in _tweak(params[field], info.annotation):
            try:
                make_aligner(name, {**params, field: candidate})
            except ConfigError:
                continue
            params[field] = candidate
            break
    return params


def _file(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _document(name: str = "fix_grad") -> dict[str, Any]:
    return yaml.safe_load(dump_config(name, regime="HS-H", provenance={"study": "s"}))


def _reject(data: Any, match: str) -> None:
    text = data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
    with pytest.raises(ConfigError, match=match):
        parse_config(text, "c.yaml")


# --- round trips -------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_defaults_round_trip_exactly(name: str, tmp_path: Path) -> None:
    aligner = make_aligner(name)
    path = write_config(tmp_path / f"{name}.yaml", aligner, regime="LS-NH")
    loaded = load_config(path)
    assert type(loaded) is type(aligner)
    assert loaded.params == aligner.params
    assert dump_config(loaded, regime="LS-NH") == path.read_text()


@pytest.mark.parametrize("name", NAMES)
def test_modified_params_round_trip_exactly(name: str, tmp_path: Path) -> None:
    params = modified_params(name)
    assert params != REGISTRY[name].Params().model_dump(), "nothing could be modified"
    provenance = {"study": f"{name}-HS-H", "trial": 7, "score": 0.1 + 0.2, "tags": ["a", "b"]}
    text = dump_config(name, params, regime="HS-H", provenance=provenance)
    config = read_config(_file(tmp_path, text))
    assert config.algorithm == name and config.regime == "HS-H"
    assert config.provenance == provenance
    assert config.make_aligner().params == make_aligner(name, params).params
    assert load_config(_file(tmp_path, text)).params.model_dump() == params
    assert dump_config(name, config.params, "HS-H", config.provenance) == text


def test_dump_is_stable_and_ordered() -> None:
    text = dump_config("fix_grad", {"initial_step_v": 4.3}, regime="HS-H")
    assert text == dump_config(make_aligner("fix_grad", {"initial_step_v": 4.3}), regime="HS-H")
    keys = [line.split(":")[0] for line in text.splitlines() if re.match(r"^\w", line)]
    assert keys == ["schema_version", "algorithm", "regime", "params", "provenance"]
    assert f"schema_version: {SCHEMA_VERSION}" in text
    fields = list(REGISTRY["fix_grad"].Params.model_fields)
    assert list(yaml.safe_load(text)["params"]) == fields


def test_regime_and_provenance_are_optional_keys() -> None:
    data = _document()
    del data["regime"], data["provenance"]
    config = parse_config(yaml.safe_dump(data))
    assert config.regime is None and config.provenance == {}


def test_config_file_is_frozen() -> None:
    config = parse_config(dump_config("cross"))
    assert isinstance(config, ConfigFile)
    with pytest.raises(Exception, match="frozen"):
        config.algorithm = "fix_grad"  # type: ignore[misc]


def test_dump_rejects_bad_params() -> None:
    with pytest.raises(ConfigError, match="initial_step_v"):
        dump_config("fix_grad", {"initial_step_v": -1.0})
    with pytest.raises(ConfigError, match="unknown aligner 'nope'"):
        dump_config("nope")


def test_write_config_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    path = write_config(tmp_path / "c.yaml", "fix_grad")
    before = path.read_text()

    def interrupted(src: str, dst: str) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_config(path, "fix_grad", {"initial_step_v": 8.0})
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]


def test_loaded_aligner_runs_like_the_original(gaussian_stage_factory) -> None:
    original = make_aligner("fix_grad", {"initial_step_v": 6.5})
    loaded = parse_config(dump_config(original)).make_aligner()
    first = original.run(gaussian_stage_factory(47.0, 71.0), seed=0)
    second = loaded.run(gaussian_stage_factory(47.0, 71.0), seed=0)
    assert isinstance(loaded, Aligner) and first.moves_v == second.moves_v


# --- rejections ----------------------------------------------------------------------


def test_rejects_unknown_algorithm_listing_the_known() -> None:
    data = _document()
    data["algorithm"] = "nope"
    _reject(data, r"algorithm='nope': unknown aligner; expected one of .*fix_grad")


def test_rejects_unknown_top_level_key() -> None:
    _reject({**_document(), "extra": 1}, r"unknown key 'extra'; expected keys schema_version")


def test_rejects_unknown_param() -> None:
    data = _document()
    data["params"]["step_size"] = 1.0
    _reject(data, r"params\.step_size: unknown parameter of fix_grad; expected one of")


@pytest.mark.parametrize("key", ["schema_version", "algorithm", "params"])
def test_rejects_missing_key(key: str) -> None:
    data = _document()
    del data[key]
    _reject(data, f"missing key '{key}'")


def test_rejects_missing_param() -> None:
    data = _document()
    del data["params"]["min_step_v"]
    _reject(data, r"params: missing fix_grad parameter\(s\) min_step_v")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("initial_step_v", "four", "initial_step_v='four': expected a number"),
        ("initial_step_v", "4.0", "initial_step_v='4.0': expected a number"),
        ("initial_step_v", True, "initial_step_v=True: expected a number"),
        ("max_iterations", 2.5, "max_iterations=2.5: expected an integer"),
        ("remeasure_start", "yes please", "remeasure_start='yes please': expected true or false"),
        ("out_of_bounds", "wrap", "out_of_bounds='wrap': expected one of 'skip' or 'clip'"),
        ("seed_grid_v", "abc", "seed_grid_v='abc': expected a list"),
    ],
)
def test_rejects_wrong_type(field: str, value: Any, message: str) -> None:
    data = _document()
    data["params"][field] = value
    _reject(data, re.escape(message))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("initial_step_v", -1.0, "initial_step_v=-1.0: expected a value greater than 0"),
        ("min_step_v", 9.0, "`min_step_v <= initial_step_v` must hold"),
    ],
)
def test_rejects_out_of_range(field: str, value: Any, message: str) -> None:
    data = _document()
    data["params"][field] = value
    _reject(data, re.escape(message))


def test_rejects_newer_schema_version() -> None:
    data = {**_document(), "schema_version": SCHEMA_VERSION + 1}
    _reject(
        data,
        re.escape(
            f"schema_version {SCHEMA_VERSION + 1} is newer than this aligntune "
            f"understands ({SCHEMA_VERSION})"
        ),
    )


@pytest.mark.parametrize("version", [0, "1", True])
def test_rejects_bad_schema_version(version: Any) -> None:
    _reject({**_document(), "schema_version": version}, "expected an integer >= 1")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("- fix_grad\n- HS-H\n", "expected a mapping with keys .* got list"),
        ("", "the file is empty"),
        ("algorithm: [fix_grad\n", "not valid YAML at line 2"),
        ("!!python/object:os.system {}\n", "not valid YAML"),
    ],
)
def test_rejects_non_mappings_and_invalid_yaml(text: str, message: str) -> None:
    _reject(text, message)


def test_rejects_bad_regime_and_provenance() -> None:
    _reject({**_document(), "regime": 3}, "regime=3: expected a regime name")
    _reject({**_document(), "provenance": [1]}, r"provenance=\[1\]: expected a mapping")


def test_rejects_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config .*missing.yaml.*No such file"):
        load_config(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path)  # a folder
    (tmp_path / "b.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(tmp_path / "b.yaml")


def test_file_errors_name_the_path(tmp_path: Path) -> None:
    data = _document()
    data["params"]["initial_step_v"] = "four"
    path = _file(tmp_path, yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=re.escape(f"{path}: params.initial_step_v='four'")):
        load_config(path)


def test_a_config_exported_before_the_seed_orders_keeps_its_listed_path() -> None:
    from algorithms.config import config_from_mapping

    params = make_aligner("fix_grad").params.model_dump(mode="json")
    assert params["seed_x_order"] == "set_display"  # today's default (the paper's set order)
    old = {k: v for k, v in params.items() if k not in ("seed_x_order", "seed_y_order")}
    data = {"schema_version": 1, "algorithm": "fix_grad", "params": old}
    assert config_from_mapping(data).params["seed_x_order"] == "listed"
    data["params"] = params
    assert config_from_mapping(data).params["seed_x_order"] == "set_display"
