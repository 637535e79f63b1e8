"""Python values as MLflow entities: metrics (with steps), params as a person reads them, tags."""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from typing import Any

from tuner.errors import TrackingError

#: Significant digits of a logged metric (what MLflow's tables and charts show).
METRIC_DIGITS = 6


def shown(value: float) -> float:
    """``value`` to :data:`METRIC_DIGITS` significant digits (infinities unchanged)."""
    return float(f"{value:.{METRIC_DIGITS}g}") if math.isfinite(value) else value


def now_ms() -> int:
    return int(time.time() * 1000)


def number(key: str, value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TrackingError(f"metric {key!r} = {value!r}; expected a number") from None


def metrics(values: Mapping[str, Any], steps: Mapping[str, Mapping[int, Any]] | None = None,
            timestamp_ms: int | None = None) -> list[Any]:
    """MLflow metrics from a mapping (step 0) and step series, skipping None and NaN.

    Values are rounded to :data:`METRIC_DIGITS` significant digits, so the runs
    table shows ``10.0361``, not ``10.0360776...``; Optuna keeps every digit.
    """
    from mlflow.entities import Metric

    out, now = [], now_ms() if timestamp_ms is None else timestamp_ms
    series = {key: {0: value} for key, value in values.items()}
    series.update({key: dict(by_step) for key, by_step in (steps or {}).items()})
    for key, by_step in series.items():
        for step, value in sorted(by_step.items()):
            if value is None:
                continue
            figure = number(key, value)
            if not math.isnan(figure):
                out.append(Metric(str(key), shown(figure), now, int(step)))
    return out


def param_text(name: str, value: Any) -> str:
    """How a param shows in MLflow: volts (``*_v``) at the stage resolution, floats short.

    ``initial_step_v=5.9861608484564774`` shows as ``5.984`` (0.008 V steps,
    :data:`algorithms.stage.RESOLUTION_V`); a list of volts element-wise; any
    other float with 6 significant digits. The exact values stay in Optuna
    (``trial.params``, from which export rebuilds the aligner's params).
    """
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(param_text(name, item) for item in value) + "]"
    if isinstance(value, bool) or not isinstance(value, float) or not math.isfinite(value):
        return str(value)
    if name.endswith("_v"):
        from algorithms.stage import RESOLUTION_V

        decimals = max(0, -math.floor(math.log10(RESOLUTION_V)))
        return repr(round(round(value / RESOLUTION_V) * RESOLUTION_V, decimals) + 0.0)
    return repr(float(f"{value:.6g}"))


def params(values: Mapping[str, Any]) -> list[Any]:
    """MLflow params shown with :func:`param_text` (cut to MLflow's length limit)."""
    from mlflow.entities import Param
    from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH

    return [Param(str(k), param_text(str(k), v)[:MAX_PARAM_VAL_LENGTH])
            for k, v in values.items()]


def tags(values: Mapping[str, Any]) -> list[Any]:
    """MLflow tags, values as text."""
    from mlflow.entities import RunTag

    return [RunTag(str(k), str(v)) for k, v in values.items()]


def chunks(items: list[Any], size: int) -> Iterable[list[Any]]:
    """``items`` in batches of at most ``size`` (MLflow's per-request limits)."""
    for start in range(0, len(items), size):
        yield items[start : start + size]
