"""Cost-aware BO: Expected Improvement per second of the move that reaches each candidate.

Beyond the paper. The loop is Local BO's (cross-scan seed, then BoTorch's
``SingleTaskGP`` in a box around the seed's best, through the same
:class:`~algorithms.bo_surrogate.Surrogate`), but each grid candidate ``t`` is
valued by

    EI(t) / cost_s(p -> t)

where ``p`` is the stage's current position and ``cost_s`` the time of that
move under the card's motion model (:meth:`MotionModel.costs_from_s`, paper
Eq. 2-3): slew plus settle, and in the H regimes the reset to the origin when
``t`` lowers x or y. So of two candidates that promise the same improvement it
picks the nearer, and it pays a reset only when the gain is worth it. Without a
motion model (``motion=None``) the card is assumed compensated with the
``slew_v_per_s`` / ``settle_s`` given as params (the HS constants by default).

``cost_weighting="proximal"`` instead multiplies EI by BoTorch's proximal
weight ``exp(-|t - x_last|^2 / (2 w^2))`` around the last measured point
(``botorch.acquisition.proximal.ProximalAcquisitionFunction``, evaluated here in
closed form; equal to BoTorch's, tested), regime-blind; ``"none"`` is plain EI
(Local BO with this seed and stop rule).

Stop: after ``patience`` iterations without improvement, or as soon as the
best candidate's EI per second falls below ``min_ei_per_s_rel`` times the best
observed power (the next move would buy less than that fraction of the power
per second it costs). Then move to the best observed point.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from pydantic import Field

from algorithms.base import Aligner, register
from algorithms.bayesian import (
    BayesianLoopParams,
    BoTorchBacked,
    CrossSeededBox,
    Surrogate,
    in_box,
)
from algorithms.botorch_compat import cached_threadpool_limits
from algorithms.cross import CrossSeedParams, seed_cross_scan
from algorithms.hints import SearchHint
from algorithms.motion import MotionModel
from algorithms.stage import Observation, Stage, best_of, sample

#: The HS regimes' slew rate (V/s) and settling time (s), for ``motion=None``.
HS_SLEW_V_PER_S = 3317.0
HS_SETTLE_S = 0.01503


class CostAwareBOParams(CrossSeedParams, BayesianLoopParams):
    """Cost-aware BO: the seed cross-scan, then EI per second of motion in a box."""

    box_half_width_v: float = Field(
        30.0,
        gt=0.0,
        description="Half width (V) of the search box around the seed's best (Local BO: 20; "
        "30 found more peaks on the default suite at no cost in time).",
    )
    n_initial: int = Field(
        1,
        ge=1,
        description="Points in the box (seed points included) before the EI loop; "
        "random points fill up to it (1: the seed's points only).",
    )
    max_iterations: int = Field(60, ge=0, description="Maximum EI iterations (measurements).")
    patience: int = Field(
        6, ge=1, description="Stop after this many EI iterations without improvement."
    )
    candidate_strategy: Literal["grid"] = Field(
        "grid", description="Candidates: the grid (the cost is scored per grid point)."
    )
    cost_weighting: Literal["ei_per_second", "proximal", "none"] = Field(
        "ei_per_second",
        description="EI per second of the move (motion model), EI times BoTorch's proximal "
        "weight around the last point, or plain EI.",
    )
    proximal_weight: float = Field(
        0.25,
        gt=0.0,
        description="Proximal weighting: length scale of the weight, in units of the box width.",
    )
    min_ei_per_s_rel: float = Field(
        0.0,
        ge=0.0,
        description="Stop when the best EI per second (1/s) falls below this fraction of the "
        "best observed power (with the log transform: this many log-power units per second); "
        "0 disables (ei_per_second only).",
    )
    slew_v_per_s: float = Field(
        HS_SLEW_V_PER_S,
        gt=0.0,
        description="Slew rate (V/s) assumed when no motion model is given.",
    )
    settle_s: float = Field(
        HS_SETTLE_S, ge=0.0, description="Settling time (s) assumed when no motion model is given."
    )


def ei_per_second(ei: np.ndarray, costs_s: np.ndarray) -> np.ndarray:
    """Expected improvement per second of motion (W/s), candidate by candidate."""
    return ei / np.maximum(costs_s, 1e-9)


def proximal_weight(unit_points: np.ndarray, last_unit: np.ndarray, weight: float) -> np.ndarray:
    """BoTorch's proximal weight ``exp(-0.5 |(x - x_last) / w|^2)`` (unit-square coordinates)."""
    d = (unit_points - last_unit) / weight
    return np.exp(-0.5 * np.einsum("ij,ij->i", d, d))


@register
class CostAwareBO(BoTorchBacked, CrossSeededBox, Aligner):
    """Cost-aware BO: GP/EI in a box around the cross-scan's best, EI per second of motion."""

    name = "cost_aware_bo"
    display_name = "Cost-aware BO"
    Params = CostAwareBOParams
    stochastic = True
    expensive = True
    regime_aware = True
    params: CostAwareBOParams

    def motion_model(self) -> MotionModel:
        """The card's motion model, or a compensated one with the params' constants."""
        if self.motion is not None:
            return self.motion
        return MotionModel(self.params.slew_v_per_s, self.params.settle_s, "compensated")

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        seed = seed_cross_scan(stage, p, hint)
        box = self.search_box(best_of(seed), stage.bounds_v)
        observations = [o for o in seed if in_box(o, box)]
        lows, highs = [box[0][0], box[1][0]], [box[0][1], box[1][1]]
        for x_v, y_v in rng.uniform(lows, highs, size=(max(0, p.n_initial - len(observations)), 2)):
            observations.append(sample(stage, float(x_v), float(y_v)))
        surrogate = Surrogate(box, p)
        grid_v = surrogate.grid_v()
        motion = self.motion_model()
        best_w = best_of(observations).power_w
        stale = 0
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**62)))
            for _ in range(p.max_iterations):
                with cached_threadpool_limits(1, "blas"):
                    choice = self.choose(surrogate, observations, grid_v, stage.position_v, motion)
                if choice is None:
                    break
                observation = sample(stage, *choice)
                observations.append(observation)
                improved = observation.power_w > best_w + p.min_improvement_rel * abs(best_w)
                stale = 0 if improved else stale + 1
                best_w = max(best_w, observation.power_w)
                if stale >= p.patience:
                    break
        final = best_of(observations)
        stage.move_to(final.x_v, final.y_v)

    def choose(
        self,
        surrogate: Surrogate,
        observations: list[Observation],
        grid_v: np.ndarray,
        position_v: tuple[float, float],
        motion: MotionModel,
    ) -> tuple[float, float] | None:
        """Fit the GP, score every grid candidate, return the best (V) or ``None`` to stop."""
        p = self.params
        best_f = surrogate.fit(observations)
        ei = surrogate.grid_acquisition(best_f)
        if p.acquisition == "logei":
            ei = ei.exp()
        ei = ei.numpy().copy()
        if p.cost_weighting == "ei_per_second":
            scores = ei_per_second(ei, motion.costs_from_s(position_v, grid_v))
        elif p.cost_weighting == "proximal":
            last = surrogate.unit(np.array(observations[-1][:2]))
            scores = ei * proximal_weight(surrogate.grid.numpy(), last, p.proximal_weight)
        else:
            scores = ei
        values = torch.from_numpy(scores)
        if p.skip_measured:
            surrogate.mask_measured(values, observations)
        index = int(torch.argmax(values))
        if p.cost_weighting == "ei_per_second" and p.min_ei_per_s_rel > 0.0:
            best_w = max(o.power_w for o in observations)
            # with outcome_transform="log" EI is in log-power units: the threshold is relative
            scale = 1.0 if p.outcome_transform == "log" else abs(best_w)
            if math.isfinite(scores[index]) and scores[index] < p.min_ei_per_s_rel * scale:
                return None
        return surrogate.to_volts(surrogate.grid_unit(index))
