"""Robust-Fit: Peak-Fit's search, its own verdict, and a recovery ladder.

Beyond the paper: the production aligner, built from what wins where it wins.

1. **First light** as Peak-Fit (:mod:`algorithms.peak_fit`): the cross-scan
   seed for wide modes, the centre-out grid when it sees nothing.
2. **Local phase** (``local_phase``): ``"fit"``, Peak-Fit's log-quadratic fit
   in a trust region with its compass polish; or ``"cobyqa"``, scipy's COBYQA
   (a model-based derivative-free trust-region solver) on minus log power from
   the brightest first-light reading, at most ``max_fit_steps`` measurements.
3. **Verdict** from the readings only (:func:`algorithms.verdict.judge_readings`):
   ``no_light`` when nothing stood ``light_ratio`` times above the floor it
   measured; ``suspect`` when a brighter reading lies elsewhere, the top is
   flat, a second local maximum stands among the readings (``second_peak``),
   the budget ran out, the envelope fit of the flank readings peaks more than
   ``envelope_tol_v`` from the best reading (``fit_disagrees``: ripple), or
   (``confirm_first``, and always after a rung) the best reading is not
   bracketed by readings within ``confirm_radius_v`` on all four sides
   (``unconfirmed_max``). Before that last check the open sides are measured
   once, ``confirm_step_v`` from the best reading: the run goes up the ladder
   only when one of them is brighter.
4. **Recovery ladder** while the verdict is ``suspect``: ``solver`` (COBYQA from
   the best reading, or the envelope's peak, with a trust radius of
   ``solver_radius_v``, at most ``rung_solver_steps`` measurements), then
   ``wide`` (the same with ``wide_radius_v`` and ``rung_wide_steps``, started on
   the second peak when there is one: a neighbouring fringe or lobe),
   then ``raster`` (a square grid of ``raster_spacing_v`` around the best
   reading, at most ``rung_raster_steps`` points). A rung with 0 steps is off.
   Each rung is judged again; the first ``ok`` ends the ladder, and the
   verdict's ``rung`` names the rung that ended the run.
5. **Lobe ring** (unless ``no_light``): ``lobe_probes`` probes on a circle of
   ``lobe_radius_per_mode`` mode diameters around the best reading, where a
   lobe the first light never touched would stand. A probe of at least
   ``lobe_fraction`` of the best that is brighter than the best, or than the
   midpoint between them, is on another hill: COBYQA climbs it (trust radius
   ``wide_radius_v``, at most ``rung_lobe_steps``; rung ``lobe``), or, with the
   climb off, the verdict is ``suspect`` (``second_lobe``).

The run ends with a move to the best measured point.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from algorithms.base import register
from algorithms.hints import SearchHint
from algorithms.peak_fit import (
    PeakFit,
    PeakFitParams,
    fit_is_trusted,
    fit_log_quadratic,
)
from algorithms.robust_search import (  # re-exported: the rungs' search primitives
    MIN_SOLVER_STEPS,
    raster_search,
    ring_points_v,
    solver_search,
)
from algorithms.stage import Observation, Stage, best_of, sample
from algorithms.verdict import (
    LIGHT_RATIO,
    Verdict,
    bracketed,
    judge_readings,
    open_sides,
    second_peaks,
    stroke_edge,
)

#: At most this many second peaks are tested for another hill (one midpoint each) ...
SECOND_HILLS = 3
#: ... once before the ladder and once at its start.
SECOND_HILL_STEPS = 2 * SECOND_HILLS
#: The ladder's rungs, in the order they run.
RUNGS: tuple[str, ...] = ("solver", "wide", "raster")


class RobustFitParams(PeakFitParams):
    """Robust-Fit hyperparameters (beyond the paper): Peak-Fit's, the verdict's, the ladder's."""

    local_phase: Literal["fit", "cobyqa"] = Field(
        "fit",
        description="Local phase after first light: Peak-Fit's fit, or scipy's COBYQA solver.",
    )
    light_ratio: float = Field(
        LIGHT_RATIO, gt=1.0,
        description="The run saw light when its brightest reading is this many times its floor.",
    )
    flank_fraction: float = Field(
        0.7, gt=0.0, lt=1.0,
        description="The envelope fit uses the readings below this fraction of the best.",
    )
    envelope_tol_v: float = Field(
        6.0, gt=0.0, le=120.0,
        description=(
            "Suspect (fit_disagrees) when the envelope fit's peak lies farther (V) "
            "from the best reading; the solver rung then starts there."
        ),
    )
    confirm_first: bool = Field(
        True,
        description="Judge the local phase's end bracketed within confirm_radius_v too.",
    )
    confirm_radius_v: float = Field(
        8.0, gt=0.0, le=60.0,
        description="After a rung, the best reading needs readings this close (V) on all sides.",
    )
    confirm_step_v: float = Field(
        4.0, ge=0.0, le=60.0,
        description=(
            "Before judging the local phase's end bracketed, measure each open side "
            "at this distance (V) from the best reading (0: an open side is suspect)."
        ),
    )
    solver_radius_v: float = Field(
        4.0, gt=0.0, le=60.0, description="Initial trust radius (V) of the solver rung."
    )
    solver_final_radius_v: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="Final trust radius (V) of the solver (local phase, rungs).",
    )
    rung_solver_steps: int = Field(
        12, ge=0, le=200, description="Measurements of the solver rung (0: off; else >= 4)."
    )
    wide_radius_v: float = Field(
        15.0, gt=0.0, le=60.0, description="Initial trust radius (V) of the wide rung."
    )
    rung_wide_steps: int = Field(
        16, ge=0, le=200, description="Measurements of the wide rung (0: off; else >= 4)."
    )
    raster_spacing_v: float = Field(
        6.0, gt=0.0, le=60.0, description="Grid spacing (V) of the raster rung."
    )
    rung_raster_steps: int = Field(
        25, ge=0, le=400, description="Points of the raster rung (a square grid; 0: off)."
    )
    lobe_probes: int = Field(
        8, ge=0, le=32,
        description="Probes on the lobe ring around the peak found (0: no lobe check).",
    )
    lobe_radius_per_mode: float = Field(
        0.55, gt=0.0, le=2.0,
        description="Radius of the lobe ring as a fraction of the mode diameter.",
    )
    lobe_fraction: float = Field(
        0.2, gt=0.0, le=1.0,
        description="A ring probe this fraction of the best reading may be another lobe.",
    )
    rung_lobe_steps: int = Field(
        16, ge=0, le=200,
        description="Measurements of the climb on a lobe the ring found (0: off; else >= 4).",
    )

    @model_validator(mode="after")
    def _solver_rungs(self) -> RobustFitParams:
        for name in ("rung_solver_steps", "rung_wide_steps", "rung_lobe_steps"):
            steps = getattr(self, name)
            if 0 < steps < MIN_SOLVER_STEPS:
                raise ValueError(
                    f"`{name} == 0 or {name} >= {MIN_SOLVER_STEPS}` must hold, got {name}={steps}"
                )
        if self.local_phase == "cobyqa" and self.max_fit_steps < MIN_SOLVER_STEPS:
            raise ValueError(
                f"`max_fit_steps >= {MIN_SOLVER_STEPS}` must hold with local_phase='cobyqa', "
                f"got max_fit_steps={self.max_fit_steps}"
            )
        return self

    def rung_steps(self) -> dict[str, int]:
        """Each rung's measurement bound, by rung name."""
        side = math.isqrt(self.rung_raster_steps)
        return {"solver": self.rung_solver_steps, "wide": self.rung_wide_steps,
                "raster": side * side}

    def lobe_steps(self) -> int:
        """Bound on the lobe check's measurements: ring, midpoints, climb."""
        if self.lobe_probes == 0:
            return 0
        return 2 * self.lobe_probes + self.rung_lobe_steps


@register
class RobustFit(PeakFit):
    """Robust-Fit (beyond the paper): Peak-Fit, its own verdict, a recovery ladder.

    See the module docstring. Regime aware like Peak-Fit.
    """

    name = "robust_fit"
    display_name = "Robust-Fit"
    Params = RobustFitParams

    def _search(
        self, stage: Stage, rng: np.random.Generator, hint: SearchHint | None = None
    ) -> None:
        p = self.params
        if p.local_phase == "fit":
            observations, ended = self._align(stage, hint)
        else:
            observations, mode_v, _ = self._first_light(stage, hint)
            taken = solver_search(stage, observations, p.trust_radius_per_mode * mode_v,
                                  p.solver_final_radius_v, p.max_fit_steps)
            ended = "budget" if taken >= p.max_fit_steps else "solver"
        label, reason = self._judge(stage, observations, ended, confirm=False)
        peaks_apart = True  # a second peak may be another hill
        if reason == "second_peak" and not self._second_hills(stage, observations):
            peaks_apart = False
            label, reason = self._judge(stage, observations, ended, confirm=False,
                                        second_peak=False)
        if label == "ok" and p.confirm_first:
            self._close_sides(stage, observations)
            label, reason = self._judge(stage, observations, ended, confirm=True,
                                        second_peak=peaks_apart)
        rung = ""
        if label == "suspect":
            label, reason, rung = self._recover(stage, observations, reason, peaks_apart)
        probe = self._lobe_probe(stage, observations) if label != "no_light" else None
        if probe is not None and p.rung_lobe_steps:
            solver_search(stage, observations, p.wide_radius_v, p.solver_final_radius_v,
                          p.rung_lobe_steps, probe)
            label, reason = self._judge(stage, observations, "lobe", confirm=False,
                                        second_peak=False)
            rung = "lobe"
        elif probe is not None:
            label, reason = "suspect", "second_lobe"
        x_best, y_best, _ = best_of(observations)
        stage.move_to(x_best, y_best)
        edge, move_x_um, move_y_um = stroke_edge((x_best, y_best), stage.bounds_v)
        trace = getattr(stage, "trace", None)
        if trace is not None:  # a TracingStage (Aligner.run): the run's verdict
            trace.verdict = Verdict(label, reason, edge, move_x_um, move_y_um, rung)

    def _judge(
        self, stage: Stage, observations: list[Observation], ended: str, confirm: bool,
        second_peak: bool = True,
    ) -> tuple[str, str]:
        """The verdict label and reason of the search so far (readings only)."""
        p = self.params
        data = np.asarray(observations, dtype=float)
        best = data[int(np.argmax(data[:, 2]))]
        known = "budget_exhausted" if ended == "budget" else ""
        if not known and ended in ("fit", "compass", "solver") and self._envelope_off(
                stage, observations) is not None:
            known = "fit_disagrees"
        if not known and confirm and not bracketed(
                data[:, :2], (best[0], best[1]), p.confirm_radius_v, stage.bounds_v):
            known = "unconfirmed_max"
        return judge_readings(data[:, :2], data[:, 2], (best[0], best[1]),
                              p.light_ratio, known, second_peak)

    def _recover(
        self, stage: Stage, observations: list[Observation], reason: str,
        second_peak: bool = True,
    ) -> tuple[str, str, str]:
        """Climb the ladder until a rung's verdict is ``ok``; label, reason and last rung.

        With a second peak among the readings (:func:`~algorithms.verdict.second_peaks`)
        on another hill (the midpoint to it is dimmer; none when ``second_peak`` is
        off) the local solver rung is skipped (when the wide rung is on) and the
        wide rung starts on that peak; without one, second peaks are not suspect.
        """
        p = self.params
        data = np.asarray(observations, dtype=float)
        best = data[int(np.argmax(data[:, 2]))]
        peaks = np.asarray([
            i for i in second_peaks(data[:, :2], data[:, 2], (best[0], best[1]))[:SECOND_HILLS]
            if second_peak and p.rung_wide_steps
            and self._other_hill(stage, observations, (best[0], best[1]), observations[int(i)])
        ], dtype=int)
        second_peak = second_peak and (bool(peaks.size) or not p.rung_wide_steps)
        label, last, climbed = "suspect", "", False
        for rung, steps in p.rung_steps().items():
            if steps == 0 or (rung == "solver" and peaks.size and p.rung_wide_steps):
                continue
            last = rung
            if rung == "raster":
                raster_search(stage, observations, p.raster_spacing_v, math.isqrt(steps))
            elif rung == "wide":
                start = observations[int(peaks[0])] if peaks.size else None
                solver_search(stage, observations, p.wide_radius_v, p.solver_final_radius_v,
                              steps, start)
                climbed = True
            else:
                envelope_v = self._envelope_off(stage, observations)
                start = None if envelope_v is None else (envelope_v[0], envelope_v[1])
                solver_search(stage, observations, p.solver_radius_v, p.solver_final_radius_v,
                              steps, start)
            # "rung": the envelope is not judged again (the solver rung started on its peak).
            label, reason = self._judge(stage, observations, "rung", confirm=True,
                                        second_peak=second_peak and not climbed)
            if label != "suspect":
                break
        return label, reason, last

    def _close_sides(self, stage: Stage, observations: list[Observation]) -> int:
        """Measure the best reading's open sides (:func:`~algorithms.verdict.open_sides`)
        at ``confirm_step_v``; at most four measurements. Returns how many."""
        p = self.params
        if p.confirm_step_v == 0.0:
            return 0
        data = np.asarray(observations, dtype=float)
        x0, y0, _ = best_of(observations)
        points = []
        for axis, sign in open_sides(data[:, :2], (x0, y0), p.confirm_radius_v, stage.bounds_v):
            offset = sign * min(p.confirm_step_v, p.confirm_radius_v)
            points.append((x0 + offset, y0) if axis == 0 else (x0, y0 + offset))
        observations += self._batch(stage, points, (x0, y0))
        return len(points)

    def _lobe_probe(
        self, stage: Stage, observations: list[Observation]
    ) -> Observation | None:
        """Probe the lobe ring around the best reading; the probe on a separate hill, if any.

        A ring probe of at least ``lobe_fraction`` of the best reading is on
        another hill when it is brighter than the best, or than the midpoint
        between the two (measured unless a reading lies there): the flank of the
        same peak falls monotonically towards it. Brightest probe first; a
        midpoint brighter than the best is returned too (the run was not on the
        top). At most ``2 * lobe_probes`` measurements (ring and midpoints).
        """
        p = self.params
        if p.lobe_probes == 0:
            return None
        x0, y0, best_w = best_of(observations)
        radius_v = p.lobe_radius_per_mode * p.mode_diameter_v
        points = ring_points_v((x0, y0), radius_v, p.lobe_probes, stage.bounds_v,
                               observations, 0.25 * radius_v)
        ring = self._batch(stage, points, (x0, y0))
        observations += ring
        for probe in sorted(ring, key=lambda o: -o[2]):
            if probe[2] < p.lobe_fraction * best_w:
                break
            if probe[2] > best_w or self._other_hill(stage, observations, (x0, y0), probe):
                return probe
            if best_of(observations)[2] > best_w:  # the midpoint outshines the peak found
                return best_of(observations)
        return None

    def _second_hills(self, stage: Stage, observations: list[Observation]) -> bool:
        """Whether one of the (at most three) second peaks among the readings is another hill."""
        data = np.asarray(observations, dtype=float)
        x0, y0, _ = best_of(observations)
        peaks = second_peaks(data[:, :2], data[:, 2], (x0, y0))
        return any(self._other_hill(stage, observations, (x0, y0), observations[int(i)])
                   for i in peaks[:SECOND_HILLS])

    @staticmethod
    def _other_hill(
        stage: Stage, observations: list[Observation], centre_v: tuple[float, float],
        probe: Observation,
    ) -> bool:
        """Whether ``probe`` stands on another hill than ``centre_v``: the midpoint is dimmer.

        The midpoint is measured (appended to ``observations``) unless a reading
        lies within a tenth of the distance from it: at most one measurement.
        """
        mid_v = (0.5 * (centre_v[0] + probe[0]), 0.5 * (centre_v[1] + probe[1]))
        tolerance_v = 0.1 * math.hypot(probe[0] - centre_v[0], probe[1] - centre_v[1])
        near = [o for o in observations
                if math.hypot(o[0] - mid_v[0], o[1] - mid_v[1]) <= tolerance_v]
        if not near:
            near = [sample(stage, *mid_v)]
            observations += near
        return max(o[2] for o in near) < probe[2]

    def _envelope_off(
        self, stage: Stage, observations: list[Observation]
    ) -> np.ndarray | None:
        """The envelope's peak (V) when it lies off the best reading by over ``envelope_tol_v``.

        The envelope is the log-quadratic fit (:func:`~algorithms.peak_fit.fit_log_quadratic`)
        of the flank readings (between ``keep_fraction`` and ``flank_fraction`` of
        the best): ripple or fringes on the top trap a local search on one fringe,
        while the flanks still point at the envelope's maximum. ``None`` when the
        flanks give no trusted fit or agree with the best reading.
        """
        p = self.params
        best_w = best_of(observations)[2]
        flanks = [o for o in observations if o[2] < p.flank_fraction * best_w]
        if len(flanks) < 7:
            return None
        fit = fit_log_quadratic(flanks, p.keep_fraction / p.flank_fraction, p.mode_diameter_v)
        if fit is None or not fit_is_trusted(fit, p.max_hessian_cond, p.max_sigma_per_mode):
            return None
        low, high = stage.bounds_v
        peak_v = np.clip(fit.peak_v(), low, high)
        x_best, y_best, _ = best_of(observations)
        if math.hypot(peak_v[0] - x_best, peak_v[1] - y_best) <= p.envelope_tol_v:
            return None
        return peak_v

    def max_steps(self) -> int:
        p = self.params
        confirm_steps = 4 if p.confirm_first and p.confirm_step_v else 0
        return (super().max_steps() + SECOND_HILL_STEPS + confirm_steps
                + sum(p.rung_steps().values()) + p.lobe_steps())
