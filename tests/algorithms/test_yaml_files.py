"""The one YAML reader: safe tags, a size and alias-bomb guard, binary files, one-line messages."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, Field

from algorithms.config import read_config
from algorithms.errors import ConfigError
from algorithms.hardware.bench import read_bench
from algorithms.yaml_files import (
    MAX_YAML_BYTES,
    MAX_YAML_NODES,
    parse_yaml,
    read_model,
    read_text,
    read_yaml,
)

#: Nine levels of nine aliases: 9 ** 9 (387 million) leaves from eleven lines.
BILLION_LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 9)}]\n" for i in range(8)
)


class _Piezo(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    slew_v_per_s: float = Field(gt=0)
    settle_s: float = Field(ge=0)


class _OwnError(Exception):
    pass


def test_a_plain_document_is_read(tmp_path: Path) -> None:
    path = tmp_path / "piezo.yaml"
    path.write_text("slew_v_per_s: 400.0\nsettle_s: 0.005\n")
    assert read_yaml(path) == {"slew_v_per_s": 400.0, "settle_s": 0.005}
    assert read_model(path, _Piezo) == _Piezo(slew_v_per_s=400.0, settle_s=0.005)


def test_a_few_aliases_are_fine() -> None:
    assert parse_yaml("base: &b {x: 1}\nother: *b\n") == {"base": {"x": 1}, "other": {"x": 1}}


def test_an_alias_bomb_is_refused_before_it_expands() -> None:
    with pytest.raises(ConfigError, match=rf"bomb.yaml: expands to \d+ YAML nodes .* at most "
                                          rf"{MAX_YAML_NODES}"):
        parse_yaml(BILLION_LAUGHS, "bomb.yaml")


def test_a_python_tag_is_not_valid_yaml() -> None:
    expected = "x.yaml: not valid YAML at line 1, column 1: could not determine a constructor"
    with pytest.raises(ConfigError, match=expected):
        parse_yaml("!!python/object/apply:os.system [echo hi]\n", "x.yaml")


def test_a_syntax_error_names_line_and_column() -> None:
    with pytest.raises(ConfigError, match=r"^x.yaml: not valid YAML at line 2, column 1: "):
        parse_yaml("a: [1, 2\n", "x.yaml")


def test_a_deep_nesting_is_one_clear_error() -> None:
    with pytest.raises(ConfigError, match="x.yaml: YAML nested too deeply"):
        parse_yaml("[" * 100_000 + "]" * 100_000, "x.yaml")


def test_a_binary_file_is_named(tmp_path: Path) -> None:
    png = tmp_path / "image.yaml"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(ConfigError, match=r"cannot read config '.*image.yaml': not UTF-8 text"):
        read_text(png, "config")
    nul = tmp_path / "nul.yaml"
    nul.write_bytes(b"a: 1\x00\x00\n")
    with pytest.raises(ConfigError, match=r"nul.yaml': a binary file \(NUL bytes\)"):
        read_yaml(nul)


def test_a_file_too_large_is_refused_without_reading_it_all(tmp_path: Path) -> None:
    path = tmp_path / "huge.yaml"
    path.write_text("# padding\n" * (MAX_YAML_BYTES // 10 + 1))
    with pytest.raises(ConfigError, match=rf"larger than {MAX_YAML_BYTES} bytes"):
        read_yaml(path, "bench file")


def test_a_missing_file_and_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot read physics file '.*nope.yaml': No such file"):
        read_yaml(tmp_path / "nope.yaml", "physics file")
    with pytest.raises(ConfigError, match="Is a directory"):
        read_yaml(tmp_path)


def test_the_callers_error_type_is_raised(tmp_path: Path) -> None:
    with pytest.raises(_OwnError, match="not valid YAML"):
        parse_yaml("a: [\n", "x.yaml", _OwnError)
    with pytest.raises(_OwnError, match="cannot read"):
        read_text(tmp_path / "nope.yaml", error=_OwnError)
    with pytest.raises(_OwnError, match=r"^--config 'x' is not valid at line"):
        parse_yaml("a: [\n", "--config 'x'", _OwnError, invalid="{source} is not valid{problem}")


def test_a_validation_error_is_one_line_naming_field_and_value(tmp_path: Path) -> None:
    path = tmp_path / "piezo.yaml"
    path.write_text("slew_v_per_s: -3\nsettle_s: 0.005\nextra: 1\n")
    with pytest.raises(ConfigError) as info:
        read_model(path, _Piezo)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    assert "slew_v_per_s=-3: Input should be greater than 0" in message
    assert "extra=1: Extra inputs are not permitted" in message
    path.write_text("- 1\n")
    with pytest.raises(ConfigError, match="expected a mapping of _Piezo fields, got list"):
        read_model(path, _Piezo)


@pytest.mark.parametrize("reader", [read_config, read_bench])
def test_configs_and_bench_files_are_guarded(tmp_path: Path, reader) -> None:
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BILLION_LAUGHS)
    with pytest.raises(ConfigError, match="bomb.yaml: expands to"):
        reader(bomb)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x00\x01\x02")
    with pytest.raises(ConfigError, match="a binary file"):
        reader(binary)
