"""The simulated fiber-array card: geometry of the readings, truth, noise, 1-channel equivalence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms import make_aligner
from algorithms.array_stage import ChannelView, channel_u_um
from algorithms.errors import StageLimitError
from tuner.sim.array_card import (
    ArrayDie,
    ArrayDieSpec,
    ChannelLandscape,
    SimulatedArrayStage,
    die_from_scenario,
    make_die,
)
from tuner.sim.probe_card import MeterNoise, SimulatedStage
from tuner.sim.scenarios import Scenario
from tuner.sim.synthetic import BUNDLED_SPECS, clean_power_w


def plane_die(rotation_rad: float, pairs=None, channels: int = 8) -> ArrayDie:
    """Channels whose truth is the plane ``1e-6 (1 + 0.01 x + 0.002 k + 0.02 (y + 80))``.

    A bilinear grid reproduces a plane exactly, so readings have closed forms.
    """
    xs, ys = np.meshgrid(np.arange(121.0), np.arange(-80.0, 201.0), indexing="ij")
    lands = tuple(
        ChannelLandscape(1e-6 * (1 + 0.01 * xs + 0.002 * k + 0.02 * (ys + 80)), (0.0, -80.0))
        for k in range(channels)
    )
    return ArrayDie("plane", lands, channel_u_um(channels), 1000.0, rotation_rad, pairs)


def test_readings_follow_the_rigid_pose_geometry() -> None:
    die = plane_die(rotation_rad=2e-3)
    stage = SimulatedArrayStage(die)
    stage.move_to(30.0, 50.0, 58.0)  # y = 54 V, d = 8 V (tilt 1 mrad)
    u = np.array(channel_u_um(8))
    y_k = 54.0 + u / 1000.0 * 8.0 - u * 2e-3 * 8.0  # tilt 1 mrad, die 2 mrad
    expected = 1e-6 * (1 + 0.3 + 0.002 * np.arange(8) + 0.02 * (y_k + 80))
    assert stage.measure() == pytest.approx(tuple(expected), rel=1e-12)
    assert stage.measurements == 1 and stage.channels == 8


def test_loopback_pairs_read_the_geometric_mean_at_the_pair_centre() -> None:
    die = plane_die(rotation_rad=0.0, pairs=((0, 7), (2, 3)))
    stage = SimulatedArrayStage(die)
    stage.move_to(10.0, 40.0, 40.0)
    fibres = die.landscapes
    p0, p7 = fibres[0].power_w(10.0, 40.0), fibres[7].power_w(10.0, 40.0)
    p2, p3 = fibres[2].power_w(10.0, 40.0), fibres[3].power_w(10.0, 40.0)
    assert stage.measure() == pytest.approx((math.sqrt(p0 * p7), math.sqrt(p2 * p3)))
    assert die.geometry.channel_u_um == pytest.approx((0.0, -127.0))


def test_actuator_limits_and_quantisation() -> None:
    stage = SimulatedArrayStage(plane_die(0.0))
    with pytest.raises(StageLimitError, match="y2=120.5"):
        stage.move_to(0.0, 0.0, 120.5)
    stage.move_to(1.0001, 2.0, 3.0)
    assert stage.position_v[0] == pytest.approx(1.0, abs=0.0041)


def test_dies_are_seeded_cached_and_within_the_documented_ranges() -> None:
    assert make_die(5) is make_die(5)
    spec = ArrayDieSpec()
    rotations = [make_die(s).die_rotation_rad for s in range(40)]
    assert max(abs(r) for r in rotations) <= 5e-3
    assert max(abs(r) for r in rotations) > 4e-3  # the range is used
    die = make_die(5)
    assert len(die.landscapes) == 8 and die.geometry.channels == 8
    assert all(spec.peak_range_v[0] <= c <= spec.peak_range_v[1] for c in die.centre_v)
    design = next(s for s in BUNDLED_SPECS if s.name == die.design)
    # a landscape node is the scan world's clean power plus the dark floor
    grid = die.landscapes[0].grid_w
    peak = np.unravel_index(int(np.argmax(grid)), grid.shape)
    assert grid[peak] <= design.peak_power_w * 1.1 + 2 * design.noise_floor_w


def test_truth_of_a_rotated_die_of_identical_channels() -> None:
    spec = BUNDLED_SPECS[0].model_copy(update={"ripple_depth": 0.0, "asymmetry": 0.0,
                                               "peak_x_v": 60.0, "peak_y_v": 60.0})
    xs, ys = np.meshgrid(np.arange(121.0), np.arange(-80.0, 201.0), indexing="ij")
    grid = clean_power_w(spec, xs, ys)
    lands = tuple(ChannelLandscape(grid, (0.0, -80.0)) for _ in range(8))
    die = ArrayDie("same", lands, channel_u_um(8), 1000.0, die_rotation_rad=3e-3)
    truth = die.truth
    # every channel can reach the peak, and the best pose tilts by the die rotation: d = 24 V
    assert truth.own_max_w == pytest.approx([spec.peak_power_w] * 8, rel=1e-3)
    assert truth.best_pose_v == pytest.approx((60.0, 60.0, 24.0), abs=0.3)
    assert truth.best_min_accuracy > 0.999
    score = die.score(60.0, 48.0, 72.0)
    assert score["min_accuracy"] == pytest.approx(truth.best_min_accuracy, abs=1e-3)
    untilted = die.score(60.0, 60.0, 60.0)  # outer channels 10.7 V off their couplers
    assert untilted["min_accuracy"] < 0.9 and untilted["uniformity_db"] > 0.3


def test_score_definitions() -> None:
    die = plane_die(0.0)
    score = die.score(0.0, 0.0, 0.0)
    powers = np.array(score["powers_w"])
    assert score["uniformity_db"] == pytest.approx(10 * math.log10(powers.max() / powers.min()))
    assert score["min_accuracy"] == pytest.approx(min(powers / np.array(die.truth.own_max_w)))


def _scenario() -> Scenario:
    spec = BUNDLED_SPECS[6]  # secondary lobe and ripple: a real climb
    xs, ys = np.meshgrid(np.arange(121.0), np.arange(121.0), indexing="ij")
    grid = clean_power_w(spec, xs, ys) + spec.noise_floor_w
    grid.flags.writeable = False
    ix, iy = np.unravel_index(int(np.argmax(grid)), grid.shape)
    peak_w = float(grid[ix, iy])
    return Scenario("synthetic_07", "scan_07", 0, 0, grid, peak_w, float(ix), float(iy))


@pytest.mark.parametrize("name", ["fix_grad", "var_grad", "cross", "local_bo"])
@pytest.mark.parametrize("noise", [None, MeterNoise(relative=0.01, absolute_w=1e-8)])
def test_one_channel_array_reproduces_the_single_channel_card(name, noise) -> None:
    scenario = _scenario()
    single = make_aligner(name).run(SimulatedStage(scenario, noise=noise, seed=4), seed=2)
    array_stage = SimulatedArrayStage(die_from_scenario(scenario), noise=noise, seed=4)
    view = ChannelView(array_stage)
    adapted = make_aligner(name).run(view, seed=2)
    assert adapted.moves_v == single.moves_v
    assert adapted.powers_w == single.powers_w
    assert adapted.final_v == single.final_v
    assert array_stage.position_v[1] == array_stage.position_v[2]  # tilt stayed 0


def test_array_fix_grad_on_one_channel_is_fix_grad_on_the_single_card() -> None:
    scenario = _scenario()
    single = make_aligner("fix_grad").run(SimulatedStage(scenario))
    trace = make_aligner("array_fix_grad").run(SimulatedArrayStage(die_from_scenario(scenario)))
    assert [(x, y1) for x, y1, _ in trace.moves_v] == single.moves_v
    assert all(y1 == y2 for _, y1, y2 in trace.moves_v)
    assert [p[0] for p in trace.powers_w] == single.powers_w


def test_spec_refuses_an_array_wider_than_its_actuators_and_bad_pairs() -> None:
    with pytest.raises(ValueError, match="wider than baseline_um=500"):
        ArrayDieSpec(baseline_um=500.0)
    with pytest.raises(ValueError, match=r"pair \(1, 1\)"):
        ArrayDieSpec(loopback="pairs", pairs=((0, 1), (1, 1)))
    die = make_die(2, ArrayDieSpec(loopback="pairs"))
    assert die.pairs == ((0, 1), (2, 3), (4, 5), (6, 7)) and die.geometry.channels == 4
