"""Array aligners: the pose solve, the peak fit, and an array contract suite.

The contract suite runs every registered aligner whose ``stage_kind`` is
``"array"`` (never chosen by name) on :class:`GaussianArrayStage`, an analytic
8-channel die with a known rotation and per-channel core offsets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from algorithms.array_aligners import fit_channel_peak, solve_pose
from algorithms.array_stage import ArrayGeometry
from algorithms.base import REGISTRY, make_aligner
from algorithms.config import dump_config, parse_config
from algorithms.errors import StageLimitError
from algorithms.stage import RESOLUTION_V

ARRAY_NAMES = sorted(n for n, cls in REGISTRY.items() if cls.stage_kind == "array")


class GaussianArrayStage:
    """N Gaussian channels (width ``sigma_v``) rotated by ``rotation_rad``; readings exact.

    Channel ``k`` at actuators ``(x, y1, y2)`` reads
    ``peak_w exp(-((x - x0_k)^2 + (y + lever_k d - u_k rot 8 - y0_k)^2) / (2 sigma^2))``.
    """

    bounds_v = (0.0, 120.0)

    def __init__(self, centre_v=(55.0, 62.0), rotation_rad=3e-3, channels=8, sigma_v=20.0,
                 jitter_v=1.0, seed=0, noise_w=0.0) -> None:
        rng = np.random.default_rng(seed)
        self.geometry = ArrayGeometry.centred(channels)
        self.channels = channels
        self.peaks_v = np.asarray(centre_v) + jitter_v * rng.uniform(-1, 1, size=(channels, 2))
        self.rotation_rad = rotation_rad
        self.sigma_v = sigma_v
        self.noise_w = noise_w
        self._rng = np.random.default_rng(seed + 1)
        self.position_v = (0.0, 0.0, 0.0)

    def move_to(self, x_v: float, y1_v: float, y2_v: float) -> None:
        for value in (x_v, y1_v, y2_v):
            if not 0.0 <= value <= 120.0:
                raise StageLimitError(f"target {value!r} V outside 0-120 V")
        self.position_v = tuple(round(v / RESOLUTION_V) * RESOLUTION_V for v in (x_v, y1_v, y2_v))

    def true_powers_w(self, x_v: float, y1_v: float, y2_v: float) -> np.ndarray:
        u = np.asarray(self.geometry.channel_u_um)
        y_k = 0.5 * (y1_v + y2_v) + self.geometry.levers() * (y2_v - y1_v)
        y_k = y_k - u * self.rotation_rad * 8
        r2 = (x_v - self.peaks_v[:, 0]) ** 2 + (y_k - self.peaks_v[:, 1]) ** 2
        return 5e-5 * np.exp(-r2 / (2 * self.sigma_v**2))

    def measure(self) -> tuple[float, ...]:
        powers = self.true_powers_w(*self.position_v)
        if self.noise_w:
            powers = np.maximum(powers + self.noise_w * self._rng.standard_normal(powers.size), 0)
        return tuple(powers.tolist())

    def min_accuracy(self) -> float:
        """Worst channel's power over its own maximum (every peak is reachable)."""
        return float(self.true_powers_w(*self.position_v).min() / 5e-5)


def test_the_array_aligners_are_registered_by_capability() -> None:
    assert {"array_peak_fit", "array_bo", "array_fix_grad"} <= set(ARRAY_NAMES)
    assert all(REGISTRY[n].stage_kind == "single" for n in ("fix_grad", "global_bo", "cross"))


def test_pose_solve_is_exact_on_exact_peaks() -> None:
    levers = ArrayGeometry.centred(8).levers()
    truth = (41.0, 63.5, -17.0)
    peaks = np.column_stack([np.full(8, truth[0]), truth[1] + levers * truth[2]])
    assert solve_pose(peaks, levers) == pytest.approx(truth, abs=1e-9)


def test_pose_solve_recovers_a_known_pose_from_noisy_peaks() -> None:
    levers = ArrayGeometry.centred(8).levers()
    sigma_v = 0.3
    # standard error of d: sigma / sqrt(N var(levers)) = 0.3 / sqrt(8 * 0.0847) = 0.36 V
    se_d = sigma_v / math.sqrt(8 * np.var(levers))
    errors = []
    for seed in range(200):
        rng = np.random.default_rng(seed)
        truth = (rng.uniform(30, 90), rng.uniform(30, 90), rng.uniform(-40, 40))
        peaks = np.column_stack([np.full(8, truth[0]), truth[1] + levers * truth[2]])
        peaks = peaks + sigma_v * rng.standard_normal(peaks.shape)
        errors.append(np.subtract(solve_pose(peaks, levers), truth))
    errors = np.array(errors)
    assert np.abs(errors.mean(axis=0)).max() < 4 * se_d / math.sqrt(200)  # unbiased
    assert errors[:, 2].std() == pytest.approx(se_d, rel=0.15)
    assert errors[:, 0].std() == pytest.approx(sigma_v / math.sqrt(8), rel=0.15)


def test_pose_solve_without_lever_spread_sets_no_tilt() -> None:
    assert solve_pose(np.array([[10.0, 20.0]]), np.array([0.0])) == (10.0, 20.0, 0.0)


def test_log_quadratic_fit_finds_an_elliptic_gaussian_peak() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(40, 60, 12)
    y = rng.uniform(50, 70, 12)
    power = 3e-5 * np.exp(-((x - 52.3) ** 2 / 800.0 + (y - 61.7) ** 2 / 500.0
                            + (x - 52.3) * (y - 61.7) / 2000.0))
    px, py, log_peak, ok = fit_channel_peak(x, y, power, np.ones(12))
    assert ok
    assert (px, py) == pytest.approx((52.3, 61.7), abs=1e-6)
    assert math.exp(log_peak) == pytest.approx(3e-5, rel=1e-6)


def test_fit_without_a_maximum_falls_back_to_the_best_reading() -> None:
    x = np.arange(8.0)
    y = np.arange(8.0) * 0.5 + np.array([0, 1, 0, 1, 0, 1, 0, 1])
    power = np.exp(0.1 * x)  # rising plane: no maximum
    assert fit_channel_peak(x, y, power, np.ones(8)) == (7.0, y[7], pytest.approx(0.7), False)


@pytest.mark.parametrize("name", ARRAY_NAMES)
@pytest.mark.parametrize("rotation_mrad", [-4.5, 0.0, 3.0])
def test_aligns_a_synthetic_8_channel_die(name: str, rotation_mrad: float) -> None:
    aligner = make_aligner(name)
    stage = GaussianArrayStage(rotation_rad=rotation_mrad * 1e-3)
    trace = aligner.run(stage, seed=0)
    assert 0 < trace.steps <= aligner.max_steps()
    assert all(0.0 <= v <= 120.0 for move in trace.moves_v for v in move)
    assert trace.measured_at[-1] < len(trace.moves_v) - 1  # ends with a move
    assert trace.final_v == stage.position_v
    assert stage.min_accuracy() >= 0.95


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_reproducible_for_a_seed(name: str) -> None:
    runs = [make_aligner(name).run(GaussianArrayStage(noise_w=1e-7, seed=3), seed=5)
            for _ in range(2)]
    assert runs[0].moves_v == runs[1].moves_v and runs[0].powers_w == runs[1].powers_w


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_deterministic_array_aligners_ignore_the_seed(name: str) -> None:
    aligner = make_aligner(name)
    if aligner.stochastic:
        pytest.skip(f"{name} declares itself stochastic")
    first = aligner.run(GaussianArrayStage(), seed=1)
    assert first.moves_v == aligner.run(GaussianArrayStage(), seed=2).moves_v


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_config_round_trip_loads_the_same_aligner(name: str) -> None:
    aligner = make_aligner(name)
    loaded = parse_config(dump_config(aligner, regime="HS-NH")).make_aligner()
    assert type(loaded) is type(aligner) and loaded.params == aligner.params
    assert loaded.stage_kind == "array"
    undocumented = [n for n, f in aligner.Params.model_fields.items() if not f.description]
    assert undocumented == []


def test_fix_grad_baseline_on_one_channel_is_fix_grad() -> None:
    from tests.algorithms.conftest import GaussianStage, Lobe  # noqa: F401  (same landscape)

    stage = GaussianArrayStage(channels=1, rotation_rad=0.0, jitter_v=0.0, centre_v=(47.0, 71.0))
    single = GaussianStage([Lobe(47.0, 71.0, 20.0, 5e-5)])
    array_trace = make_aligner("array_fix_grad").run(stage)
    single_trace = make_aligner("fix_grad").run(single)
    assert [(x, y1) for x, y1, _ in array_trace.moves_v] == single_trace.moves_v
    assert all(y1 == y2 for _, y1, y2 in array_trace.moves_v)
    assert [p[0] for p in array_trace.powers_w] == pytest.approx(single_trace.powers_w, rel=1e-12)


@pytest.mark.parametrize("name", ARRAY_NAMES)
def test_a_single_channel_stage_is_refused_by_name(name: str, gaussian_stage) -> None:
    from algorithms.errors import AlignmentError

    with pytest.raises(AlignmentError, match="ArrayStage.*GaussianStage"):
        make_aligner(name).run(gaussian_stage)
