"""Round trips for all inputs: scan CSVs (write_scan/read_scan) and aligner configs.

* Any valid scan (16+ distinct points in 0-120 V, not collinear, power >= 0)
  written by ``write_scan`` reads back equal, bit for bit (``repr`` floats).
* Any one corrupted cell (empty, text, NaN, inf, negative power, a voltage
  outside 0-120 V) is refused with a ScanFormatError naming its line.
* For every registered aligner, params drawn from its search space survive
  dump_config -> parse_config unchanged, and build the same aligner.
"""

from __future__ import annotations

import numpy as np
import optuna
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from algorithms import REGISTRY
from algorithms.config import dump_config, parse_config
from tuner.errors import ScanFormatError
from tuner.sim.scans import Scan, read_scan, write_scan

LAWS = settings(derandomize=True, max_examples=30, deadline=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])
optuna.logging.set_verbosity(optuna.logging.WARNING)

volts = st.floats(0.0, 120.0, allow_nan=False)
power = st.floats(0.0, 1e-2, allow_nan=False)


@st.composite
def scans(draw) -> Scan:
    points = draw(st.lists(st.tuples(volts, volts), min_size=16, max_size=40,
                           unique=True))
    points = [(0.0, 0.0), (120.0, 0.0), (0.0, 120.0), *points]  # never collinear
    points = list(dict.fromkeys(points))
    powers = draw(st.lists(power, min_size=len(points), max_size=len(points)))
    xy = np.array(points)
    return Scan("s", xy[:, 0], xy[:, 1], np.array(powers))


@LAWS
@given(scans())
def test_any_valid_scan_round_trips(tmp_path_factory, scan) -> None:
    path = tmp_path_factory.mktemp("scan") / "s.csv"
    write_scan(scan, path)
    back = read_scan(path)
    assert back.name == "s"
    for got, want in ((back.x_v, scan.x_v), (back.y_v, scan.y_v), (back.power_w, scan.power_w)):
        assert np.array_equal(np.asarray(got), np.asarray(want))


BAD = {"x": ["", "abc", "nan", "inf", "-0.5", "120.5"],
       "y": ["", "1,5", "NaN", "-inf", "-3", "500"],
       "power": ["", "watt", "nan", "inf", "-1e-9"]}


@LAWS
@given(scans(), st.data())
def test_any_corrupted_cell_is_refused_naming_its_line(tmp_path_factory, scan, data) -> None:
    path = tmp_path_factory.mktemp("scan") / "s.csv"
    write_scan(scan, path)
    lines = path.read_text().splitlines()
    row = data.draw(st.integers(1, len(lines) - 1))  # a data row (line row + 1 of the file)
    column = data.draw(st.sampled_from(["x", "y", "power"]))
    bad = data.draw(st.sampled_from(BAD[column]))
    cells = lines[row].split(",")
    cells[("x", "y", "power").index(column)] = f'"{bad}"' if "," in bad else bad
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScanFormatError, match=rf": line {row + 1}: {column}"):
        read_scan(path)


SPACES = sorted(REGISTRY)


@pytest.mark.parametrize("name", SPACES)
@settings(derandomize=True, max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_every_aligners_params_round_trip_through_a_config(name, seed) -> None:
    from search_spaces import suggest

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    params = suggest(name, study.ask())
    text = dump_config(name, params, regime="HS-H")
    config = parse_config(text)
    assert config.algorithm == name and config.regime == "HS-H"
    assert config.aligner_params() == params
    assert config.make_aligner().params == params
    assert parse_config(dump_config(name, config.aligner_params(), regime="HS-H")) == config
