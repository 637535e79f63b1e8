"""The MLflow run of one ``aligntune benchmark``: it spans the work and reads at a glance.

The run is created before the benchmark starts (RUNNING while it works) and
ended after it: FINISHED, FAILED (an exception, named in ``aligntune.failure``)
or KILLED (Ctrl-C). What it holds:

* one nested run per aligner (run name = the aligner, tag ``aligntune.kind=benchmark_aligner``)
  holding its headline metrics (:data:`HEADLINE`), named ``<statistic>/<regime>``
  (e.g. ``success_pct/HS-H``) and rounded (:data:`DECIMALS`): MLflow's chart view
  then draws one bar chart per statistic and regime with a bar per aligner. The
  statistics: success rate in %, mean alignment time in a.u., expected seconds per
  die (:func:`tuner.eval.cost.expected_cost`, 60 s per failure) and the data-profile
  score. Nothing constant per run (run counts, error counts) is a metric; NaN values
  (a regime without score bounds) are left out;
* the full tables as MLflow tables (``tables/headline.json``, ``tables/summary.json``,
  ``tables/expected_cost.json``), on the benchmark's own run, with the interval bounds
  named ``*_ci95_low``/``*_ci95_high``. MLflow's table view sorts a column as text in
  natural order (digit runs compared as integers), so every number of a column is
  written with the same count of decimals (:func:`sortable_table`): a sorted column
  is then in numeric order;
* every file of the output folder (``results.csv``, ``summary.csv``, ``summary.md``,
  the figures) as artifacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from tuner.tracking import tags as T
from tuner.tracking.provenance import process_tags, provenance
from tuner.tracking.tracker import BENCHMARK_EXPERIMENT, Tracker, tracking_errors
from tuner.tracking.uris import first_line

if TYPE_CHECKING:
    import pandas as pd

#: Statistic -> the table it comes from (``summary``: profiles.summary_table, ``cost``: cost_table).
HEADLINE = {
    "success_pct": "summary",
    "mean_time_au": "summary",
    "expected_s_per_die": "cost",
    "score": "summary",
}

#: Decimals each headline statistic is logged (and shown) with.
DECIMALS = {"success_pct": 2, "mean_time_au": 3, "expected_s_per_die": 2, "score": 4}

#: ``aligntune.kind`` of an aligner's nested run under a benchmark run.
ALIGNER_KIND = "benchmark_aligner"

#: Interval columns as the MLflow tables name them (the CSV files keep their own names).
_TABLE_NAMES = {
    "success_low_pct": "success_ci95_low_pct", "success_high_pct": "success_ci95_high_pct",
    "success_low": "success_ci95_low", "success_high": "success_ci95_high",
    "expected_s_low": "expected_s_ci95_low", "expected_s_high": "expected_s_ci95_high",
    "expected_au_low": "expected_au_ci95_low", "expected_au_high": "expected_au_ci95_high",
}


def headline_table(summary: pd.DataFrame, results: pd.DataFrame) -> pd.DataFrame:
    """One row per aligner x regime: the :data:`HEADLINE` statistics and their intervals.

    Args:
        summary: :func:`tuner.eval.profiles.summary_table` of the benchmark.
        results: the benchmark's ``results.csv`` frame.
    """
    from tuner.eval.cost import cost_table

    cost = cost_table(results)[["algorithm", "regime", "expected_s_per_die",
                                "expected_s_low", "expected_s_high"]]
    keep = ["algorithm", "regime", "success_pct", "success_low_pct", "success_high_pct",
            "mean_time_au", "score"]
    table = summary[[c for c in keep if c in summary.columns]].merge(
        cost, on=["algorithm", "regime"], how="left")
    return table.rename(columns=_TABLE_NAMES)


def headline_metrics(table: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Aligner -> ``<statistic>/<regime>`` -> rounded value of each :data:`HEADLINE` statistic.

    NaN values are left out; an aligner with none has an empty mapping.
    """
    import math

    out: dict[str, dict[str, float]] = {}
    for row in table.to_dict("records"):
        metrics = out.setdefault(str(row["algorithm"]), {})
        for statistic in HEADLINE:
            value = row.get(statistic)
            if value is not None and math.isfinite(float(value)):
                metrics[f"{statistic}/{row['regime']}"] = round(float(value),
                                                                DECIMALS[statistic])
    return out


def sortable_table(table: pd.DataFrame, digits: int = 4) -> pd.DataFrame:
    """``table`` with every float column as text with one count of decimals per column.

    MLflow's table view sorts cells as text in natural order, which puts ``1.171``
    before ``1.1291``; with the same count of decimals in a column that order is the
    numeric one. A column gets the fewest decimals (at most ``digits``) that keep
    ``digits`` significant digits of its smallest non-zero magnitude, and at least
    one; NaN stays missing (null in the JSON).
    """
    import math

    import numpy as np
    from pandas.api.types import is_float_dtype

    out = table.copy()
    for column in out.columns:
        values = out[column]
        if not is_float_dtype(values.dtype):
            continue
        finite = values[np.isfinite(values.astype(float))]
        nonzero = finite[finite != 0].abs()
        smallest = float(nonzero.min()) if len(nonzero) else 1.0
        decimals = min(digits, max(1, digits - 1 - math.floor(math.log10(smallest))))
        out[column] = [None if not math.isfinite(v) else f"{v:.{decimals}f}"
                       for v in values.astype(float)]
    return out


class BenchmarkRun:
    """Context manager: the benchmark's MLflow run, open for the ``with`` block.

    ``with BenchmarkRun(uri, name, tags, params) as run: ...; run.log_outputs(...)``.
    Leaving the block ends the run FINISHED, FAILED on an exception, KILLED on Ctrl-C.

    Args:
        tracking_uri: MLflow tracking URI (None: the default store).
        run_name: the run's name (the output folder's name).
        tags: extra tags (e.g. ``aligntune.out_dir``).
        params: the benchmark's settings.
    """

    def __init__(self, tracking_uri: str | None, run_name: str, tags: dict, params: dict) -> None:
        self.tracker = Tracker(tracking_uri, BENCHMARK_EXPERIMENT)
        self.run_name = run_name
        self.tags = {T.KIND: "benchmark", **process_tags(), **provenance(), **tags}
        self.params = params
        self.run_id: str | None = None

    def __enter__(self) -> BenchmarkRun:
        self.tracker.close_abandoned_parent_runs("benchmark")  # a SIGKILLed benchmark's run
        self.run_id = self.tracker._create_run(self.run_name, self.tags, self.params, {})
        return self

    def log_outputs(self, out_dir: Path, summary: pd.DataFrame, results: pd.DataFrame) -> None:
        """Log the headline metrics, the tables and every file of ``out_dir``."""
        from tuner.eval.cost import cost_table

        if self.run_id is None:
            raise RuntimeError("BenchmarkRun.log_outputs outside its with block")
        headline = headline_table(summary, results)
        for algorithm, metrics in headline_metrics(headline).items():
            self._log_aligner_run(algorithm, metrics)
        tables = {"headline": headline,
                  "summary": summary.rename(columns=_TABLE_NAMES),
                  "expected_cost": cost_table(results).rename(columns=_TABLE_NAMES)}
        with tracking_errors(self.tracker.tracking_uri):
            for name, table in tables.items():
                self.tracker.client.log_table(self.run_id, data=sortable_table(table),
                                              artifact_file=f"tables/{name}.json")
        self.tracker.log_artifact(self.run_id, Path(out_dir))

    def _log_aligner_run(self, algorithm: str, metrics: dict[str, float]) -> None:
        """One aligner's headline metrics as a finished run nested under the benchmark's."""
        assert self.run_id is not None
        tags = {T.KIND: ALIGNER_KIND, T.PARENT: self.run_id, T.ALGORITHM: algorithm}
        run_id = self.tracker._create_run(algorithm, tags, {}, metrics)
        with tracking_errors(self.tracker.tracking_uri):
            self.tracker.client.set_terminated(run_id, "FINISHED")

    def log_files(self, out_dir: Path, metrics: dict[str, float]) -> None:
        """Log ``metrics`` (the finite ones) and every file of ``out_dir`` (a wafer campaign)."""
        import math

        if self.run_id is None:
            raise RuntimeError("BenchmarkRun.log_files outside its with block")
        finite = {k: float(v) for k, v in metrics.items() if math.isfinite(float(v))}
        self.tracker._log_batch(self.run_id, {}, finite, {})
        self.tracker.log_artifact(self.run_id, Path(out_dir))

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        if self.run_id is None:
            return False
        if exc is None:
            status, tags = "FINISHED", {}
        else:
            status = "KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED"
            tags = {T.FAILURE: first_line(exc)}
        try:
            self.tracker.finish_parent_run(self.run_id, {}, tags, status=status)
        except Exception:  # noqa: BLE001 - never hide the benchmark's own error
            if exc is None:
                raise
        return False


def table_metrics(table: pd.DataFrame, keys: Sequence[str]) -> dict[str, float]:
    """``<column>/<key values joined by />`` -> value of every numeric column of ``table``."""
    out = {}
    for row in table.to_dict("records"):
        suffix = "/".join(str(row[k]) for k in keys)
        out.update({f"{name}/{suffix}": float(value) for name, value in row.items()
                    if name not in keys and isinstance(value, (int, float))
                    and not isinstance(value, bool)})
    return out


def log_benchmark_run(tracking_uri: str | None, out_dir: Path, summary: pd.DataFrame,
                      results: pd.DataFrame, tags: dict, params: dict) -> str:
    """Log an already finished benchmark as one run of experiment ``benchmark``; return its id.

    Prefer :class:`BenchmarkRun` around the work, so the run spans it; this one
    starts and ends the run now.
    """
    with BenchmarkRun(tracking_uri, Path(out_dir).name, tags, params) as run:
        run.log_outputs(out_dir, summary, results)
    assert run.run_id is not None
    return run.run_id
