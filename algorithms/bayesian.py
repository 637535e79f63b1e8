"""Local BO and Global BO on BoTorch (paper Algorithms 4 and 5).

Both aligners share one loop (:func:`bayesian_loop`): fit a BoTorch
``SingleTaskGP`` to the observations inside the search box, pick the next point
by Expected Improvement (paper Eq. 4), measure it, stop after ``patience``
iterations without improvement of the best observed power, then move to the
best OBSERVED point.

The surrogate (GP fit and acquisition) is :class:`algorithms.bo_surrogate.Surrogate`,
the hyperparameters are in :mod:`algorithms.bo_params`; both are re-exported here.

Hints (:mod:`algorithms.hints`): Local BO seeds with the hinted cross; Global
BO draws its Latin hypercube in the hinted box (the GP's prior region), adds the
unhinted one over the whole range when those points see no light, and keeps
the whole range as its search box.

Randomness (random box points, Latin hypercube, BoTorch's fit retries and
``optimize_acqf`` restarts) all comes from the ``rng`` given to ``_search``:
torch is reseeded from it inside a forked RNG state, so a seed reproduces the
trace exactly and the global torch RNG is left untouched.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.stats import qmc

from algorithms.base import Aligner, register
from algorithms.bo_params import BayesianLoopParams, GlobalBOParams, LocalBOParams
from algorithms.bo_surrogate import DTYPE, Box, Surrogate
from algorithms.botorch_compat import closed_form_supported, lean_fitting
from algorithms.cross import seed_cross_scan
from algorithms.hints import SearchHint, found_light, hint_box_v
from algorithms.stage import Observation, Stage, best_of, clip_v, sample

__all__ = [
    "DTYPE", "BayesianLoopParams", "BoTorchBacked", "Box", "CrossSeededBox", "GlobalBO",
    "GlobalBOParams", "LocalBO", "LocalBOParams", "Observation", "Surrogate", "bayesian_loop",
    "box_around", "in_box", "lean_fitting",
]


def box_around(centre: Observation, half_v: float, bounds_v: tuple[float, float]) -> Box:
    """The box ``centre +- half_v`` on each axis, clipped to ``bounds_v`` (V)."""
    return tuple(
        (clip_v(c - half_v, bounds_v), clip_v(c + half_v, bounds_v))
        for c in (centre.x_v, centre.y_v)
    )


def in_box(observation: Observation, box: Box) -> bool:
    """Whether ``observation`` lies inside ``box`` (edges included)."""
    (x_low, x_high), (y_low, y_high) = box
    return x_low <= observation.x_v <= x_high and y_low <= observation.y_v <= y_high


def bayesian_loop(
    stage: Stage,
    observations: list[Observation],
    box: Box,
    params: BayesianLoopParams,
    rng: np.random.Generator,
) -> list[Observation]:
    """The EI loop and final move (Alg. 4 lines 12-21, Alg. 5 lines 3-12).

    Args:
        stage: the stage to drive.
        observations: the initial design (all inside ``box``); extended in place.
        box: the search box in volts.
        params: the loop hyperparameters.
        rng: source of the torch seed.

    Returns:
        All observations, the initial design first.
    """
    surrogate = Surrogate(box, params)
    best_w = best_of(observations).power_w
    stale = 0
    torch_seed = int(rng.integers(2**62))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(torch_seed)
        for _ in range(params.max_iterations):
            observation = sample(stage, *surrogate.suggest(observations))
            observations.append(observation)
            improved = observation.power_w > best_w + params.min_improvement_rel * abs(best_w)
            stale = 0 if improved else stale + 1
            best_w = max(best_w, observation.power_w)
            if stale >= params.patience:
                break
    final = best_of(observations)
    stage.move_to(final.x_v, final.y_v)
    return observations


class BoTorchBacked:
    """Mixin of the BO aligners: building one runs the private-API checks (once a process).

    A failed check warns once and the aligner runs BoTorch's own path
    (:func:`~algorithms.botorch_compat.closed_form_supported`).
    """

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        closed_form_supported()


class CrossSeededBox:
    """Search box, step budget and hint budget of a BO aligner seeded by the cross scan.

    Shared by :class:`LocalBO` and :class:`algorithms.cost_aware_bo.CostAwareBO`:
    both run the cross scan, then BO in a ``+- box_half_width_v`` box around its
    best point with at most ``n_initial - 1`` extra random points.
    """

    params: LocalBOParams

    def search_box(self, centre: Observation, bounds_v: tuple[float, float]) -> Box:
        """The box ``centre +- box_half_width_v`` clipped to ``bounds_v`` (V)."""
        return box_around(centre, self.params.box_half_width_v, bounds_v)

    def max_steps(self) -> int:
        # the seed's best point is always in the box, so at most n_initial - 1 random points
        p = self.params
        return p.seed_steps() + p.n_initial - 1 + p.max_iterations

    def hint_steps(self) -> int:
        return 2 * SearchHint(0.0, 0.0, 1.0).points_per_line - 1


@register
class LocalBO(BoTorchBacked, CrossSeededBox, Aligner):
    """Local BO (paper Algorithm 4): cross-scan seed, then GP/EI in a +-20 V box."""

    name = "local_bo"
    display_name = "Local BO"
    paper_order = 3
    Params = LocalBOParams
    stochastic = True
    expensive = True
    params: LocalBOParams

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        seed = seed_cross_scan(stage, p, hint)
        centre = best_of(seed)
        box = self.search_box(centre, stage.bounds_v)
        observations = [o for o in seed if in_box(o, box)]
        n_random = max(0, p.n_initial - len(observations))
        lows = [box[0][0], box[1][0]]
        highs = [box[0][1], box[1][1]]
        for x_v, y_v in rng.uniform(lows, highs, size=(n_random, 2)):
            observations.append(sample(stage, float(x_v), float(y_v)))
        bayesian_loop(stage, observations, box, p, rng)



@register
class GlobalBO(BoTorchBacked, Aligner):
    """Global BO (paper Algorithm 5): Latin hypercube over 0-120 V, then GP/EI."""

    name = "global_bo"
    display_name = "Global BO"
    paper_order = 4
    Params = GlobalBOParams
    stochastic = True
    expensive = True
    params: GlobalBOParams

    uses_hint = True

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        low_v, high_v = stage.bounds_v
        box: Box = ((low_v, high_v), (low_v, high_v))
        observations: list[Observation] = []
        if hint is not None:
            (x_low, x_high), (y_low, y_high) = hint_box_v(hint, stage.bounds_v)
            design = qmc.LatinHypercube(d=2, rng=rng).random(p.n_initial)
            observations = [
                sample(stage, float(x_v), float(y_v))
                for x_v, y_v in qmc.scale(design, [x_low, y_low], [x_high, y_high])
            ]
            if found_light([o.power_w for o in observations], hint):
                bayesian_loop(stage, observations, box, p, rng)
                return
        design = qmc.LatinHypercube(d=2, rng=rng).random(p.n_initial)
        observations += [
            sample(stage, float(x_v), float(y_v))
            for x_v, y_v in qmc.scale(design, [low_v, low_v], [high_v, high_v])
        ]
        bayesian_loop(stage, observations, box, p, rng)

    def max_steps(self) -> int:
        return self.params.n_initial + self.params.max_iterations

    def hint_steps(self) -> int:
        return self.params.n_initial
