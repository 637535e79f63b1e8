"""The simulated wafer: die map, probe order, a reproducible field with its documented spread."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.stage import VOLTS_PER_UM
from tuner.sim.wafer import WaferField, WaferParams, die_map, make_wafer, sample_field

STILL = dict(offset_um=0.0, rotation_urad=0.0, scale_ppm=0.0, bow_um=0.0, tilt_urad=0.0,
             drift_um_per_h=0.0, scatter_um=0.0)


def test_die_map_has_about_200_dies_inside_the_usable_disc() -> None:
    params = WaferParams()
    dies = die_map(params)
    assert len(dies) == 208
    radius = 150.0 - 3.0
    for die in dies:
        for sx in (-0.5, 0.5):
            for sy in (-0.5, 0.5):
                assert math.hypot(die.x_mm + sx * 17.0, die.y_mm + sy * 17.0) <= radius + 1e-9
    assert [d.order for d in dies] == list(range(len(dies)))
    assert len({d.index for d in dies}) == len(dies)
    assert min(d.row for d in dies) == 0 and min(d.col for d in dies) == 0


def test_serpentine_order_alternates_the_row_direction() -> None:
    dies = die_map(WaferParams())
    rows: dict[int, list[int]] = {}
    for die in dies:
        rows.setdefault(die.row, []).append(die.col)
    for k, row in enumerate(sorted(rows)):
        cols = rows[row]
        assert cols == sorted(cols, reverse=k % 2 == 1)
    raster = die_map(WaferParams(order="raster"))
    assert all(a.row < b.row or a.col < b.col for a, b in zip(raster, raster[1:]))


def test_the_wafer_is_reproducible_per_seed() -> None:
    a, b = make_wafer(3, 1, dies=20), make_wafer(3, 1, dies=20)
    assert [d.optimum_v for d in a] == [d.optimum_v for d in b]
    assert [d.spec for d in a] == [d.spec for d in b]
    other = make_wafer(3, 2, dies=20)
    assert [d.optimum_v for d in other] != [d.optimum_v for d in a]
    # One design per campaign: the dies of two wafers share the family draw.
    assert a[0].spec.rotation_deg == other[0].spec.rotation_deg


def test_field_terms_by_hand() -> None:
    field = WaferField(offset_um=(1.0, -2.0), rotation_rad=1e-5, scale=(2e-6, 0.0), bow_um=0.0,
                       tilt_rad=(0.0, 0.0), drift_um_per_h=(0.5, 0.0), radius_mm=147.0,
                       lateral_per_height=0.14)
    # At (100, 0) mm: scale 2 ppm -> 0.2 um in x; rotation 10 urad -> 1 um in y.
    assert field.shift_um(100.0, 0.0, 0.0) == pytest.approx((1.2, -1.0))
    # At (0, 100) mm after 2 h: rotation -> -1 um in x, drift +1 um in x.
    assert field.shift_um(0.0, 100.0, 2.0) == pytest.approx((1.0 - 1.0 + 1.0, -2.0))
    bowed = WaferField((0.0, 0.0), 0.0, (0.0, 0.0), 10.0, (0.0, 0.0), (0.0, 0.0), 147.0, 0.14)
    # Bow 10 um at the edge -> 1.4 um along x; none at the centre.
    assert bowed.shift_um(147.0, 0.0, 0.0) == pytest.approx((1.4, 0.0))
    assert bowed.shift_um(0.0, 0.0, 0.0) == (0.0, 0.0)


def test_sampled_fields_have_the_documented_spread() -> None:
    params = WaferParams()
    fields = [sample_field(params, np.random.default_rng([5, k])) for k in range(2000)]
    offsets = np.array([f.offset_um for f in fields])
    assert offsets.std(axis=0) == pytest.approx([2.0, 2.0], rel=0.08)
    assert np.std([f.rotation_rad for f in fields]) == pytest.approx(20e-6, rel=0.08)
    assert np.std([f.bow_um for f in fields]) == pytest.approx(8.0, rel=0.08)
    assert np.hypot(*np.array([f.drift_um_per_h for f in fields]).T) == pytest.approx(0.5)


def test_die_scatter_alone_has_its_sigma_in_volts() -> None:
    params = WaferParams(**{**STILL, "scatter_um": 0.5})
    optima = np.array([d.optimum_v for d in make_wafer(0, 0, params)])
    shift_v = optima - [params.nominal_x_v, params.nominal_y_v]
    assert shift_v.mean(axis=0) == pytest.approx([0.0, 0.0], abs=0.6)
    assert shift_v.std(axis=0) == pytest.approx([0.5 * VOLTS_PER_UM] * 2, rel=0.15)
    still = np.array([d.optimum_v for d in make_wafer(0, 0, WaferParams(**STILL))])
    assert np.all(still == [60.0, 60.0])


def test_optima_stay_inside_the_window_and_the_ground_truth_peaks_there() -> None:
    params = WaferParams()
    for wafer in range(5):
        for die in make_wafer(1, wafer, params):
            shift_um = math.hypot(die.optimum_v[0] - 60.0, die.optimum_v[1] - 60.0) / 8.0
            assert shift_um <= params.max_shift_um + 1e-9
    die = make_wafer(1, 0, dies=1)[0]
    scenario = die.scenario()
    assert scenario.grid_w.shape == (121, 121)
    assert abs(scenario.peak_x - die.optimum_v[0]) <= 1.5
    assert abs(scenario.peak_y - die.optimum_v[1]) <= 1.5
    assert scenario.max_power_w == pytest.approx(die.spec.peak_power_w, rel=0.02)
