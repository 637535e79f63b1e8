"""The bench file: shipped examples load, inconsistent limits and bad values are refused."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from algorithms.errors import ConfigError
from algorithms.hardware.bench import BenchConfig, bench_from_mapping, read_bench

BENCHES = Path(__file__).resolve().parents[3] / "docs" / "benches"


def mapping(**changes: Any) -> dict[str, Any]:
    data = yaml.safe_load((BENCHES / "emulator.yaml").read_text())
    for dotted, value in changes.items():
        *path, key = dotted.split("__")
        node = data
        for part in path:
            node = node[part]
        node[key] = value
    return data


@pytest.mark.parametrize("name", ["emulator.yaml", "example_real.yaml"])
def test_shipped_bench_files_load(name: str) -> None:
    bench = read_bench(BENCHES / name)
    assert isinstance(bench, BenchConfig)
    assert bench.bounds_v == (0.0, 120.0)
    assert bench.piezo.hard_limit_v <= bench.piezo.controller_max_v


def test_emulator_bench_addresses_both_instruments_on_one_socket() -> None:
    bench = read_bench(BENCHES / "emulator.yaml")
    assert bench.piezo.resource == bench.meter.resource == "TCPIP::127.0.0.1::5025::SOCKET"


def test_real_bench_terminations_are_control_characters() -> None:
    bench = read_bench(BENCHES / "example_real.yaml")
    assert bench.piezo.read_termination == "\r" and bench.meter.read_termination == "\n"
    assert bench.piezo.init_commands == ("echo=0",)


def test_hard_limit_above_the_controller_is_refused() -> None:
    with pytest.raises(ConfigError, match=(
        "hard_limit_v=160.0 V exceeds the controller's own limit controller_max_v=150.0 V"
    )):
        bench_from_mapping(mapping(piezo__hard_limit_v=160.0))


def test_axis_range_beyond_the_hard_limit_is_refused() -> None:
    data = mapping(piezo__hard_limit_v=100.0)
    with pytest.raises(ConfigError, match=(
        r"axes.x.max_v=120.0 V maps to 120 controller V, outside 0-100 V \(piezo.hard_limit_v\)"
    )):
        bench_from_mapping(data)


def test_offset_counts_against_the_hard_limit() -> None:
    data = mapping(axes__y={"channel": "y", "max_v": 120.0, "offset_v": 10.0})
    with pytest.raises(ConfigError, match="axes.y.max_v=120.0 V maps to 130 controller V"):
        bench_from_mapping(data)


@pytest.mark.parametrize("changes, expected", [
    ({"axes__y": {"channel": "x"}}, "axes.x and axes.y both use channel 'x'"),
    ({"axes__x": {"channel": "x", "min_v": 50.0, "max_v": 40.0}}, "min_v=50.0 V must be below"),
    ({"axes__x": {"channel": "x", "max_v": 130.0}}, "axes.x.max_v=130.0"),
    ({"piezo__settle_s": "0.1"}, "piezo.settle_s='0.1'"),
    ({"meter__averaging_count": 0}, "meter.averaging_count=0"),
    ({"meter__colour": "red"}, "meter.colour='red'"),
    ({"schema_version": 2}, "schema_version 2 is newer"),
])
def test_bad_values_are_named(changes: dict[str, Any], expected: str) -> None:
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        bench_from_mapping(mapping(**changes), "bench.yaml")


def test_unreadable_and_non_mapping_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read bench file"):
        read_bench(tmp_path / "missing.yaml")
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a bench mapping with keys piezo, meter, axes"):
        read_bench(path)
    path.write_text("piezo: [\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        read_bench(path)


def test_stage_and_controller_frames_round_trip() -> None:
    bench = bench_from_mapping(
        mapping(axes__x={"channel": "z", "offset_v": 2.5, "scale": 0.5, "max_v": 100.0})
    )
    axis = bench.axes.x
    assert axis.to_controller_v(40.0) == 22.5  # 2.5 + 0.5 * 40
    assert axis.to_stage_v(22.5) == 40.0
    assert bench.bounds_v == (0.0, 100.0)
