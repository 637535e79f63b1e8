"""An aligner's own verdict on its run, from its measurements only.

Every run ends with a :class:`Verdict`: the aligner's judgement of whether it
found the optimum, computed from what it measured (never from a ground truth,
which a real card does not have). The harness reports it beside the truth's
judgement, so a failure the aligner noticed can be told from one it did not.

Labels:
    ``ok``: the final position looks like the optimum.
    ``suspect``: something in the readings says otherwise; ``reason`` says what.
    ``no_light``: nothing above the floor the aligner measured: the optimum is
    outside the stroke (or the die is dark).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

#: The verdict labels, in the order reports list them.
VERDICT_LABELS: tuple[str, ...] = ("ok", "suspect", "no_light")
VerdictLabel = Literal["ok", "suspect", "no_light"]


@dataclass(frozen=True)
class Verdict:
    """How an aligner judged its own run.

    Attributes:
        verdict: ``ok``, ``suspect`` or ``no_light``.
        reason: why it is not ``ok`` (a short snake_case phrase such as
            ``not_local_max``, ``brighter_reading_elsewhere``, ``budget_exhausted``,
            ``fit_disagrees``, ``error``); empty when ``ok``.
        at_stroke_edge: the position found lies on the 0 V or 120 V limit of an axis.
        coarse_move_x_um: suggested coarse-stage move along X in micrometres for a
            prober that has one (0 when the optimum is inside the stroke).
        coarse_move_y_um: the same along Y.
        rung: the recovery rung that ended the run (empty: no recovery ran).
    """

    verdict: VerdictLabel = "ok"
    reason: str = ""
    at_stroke_edge: bool = False
    coarse_move_x_um: float = 0.0
    coarse_move_y_um: float = 0.0
    rung: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICT_LABELS:
            raise ValueError(
                f"verdict must be one of {', '.join(VERDICT_LABELS)}, but got {self.verdict!r}"
            )

    def as_dict(self) -> dict[str, Any]:
        """The verdict as plain values (for JSON, CSV rows and MLflow)."""
        return asdict(self)
