"""The MLflow run of one ``aligntune benchmark``: it spans the work and reads at a glance.

The run is created before the benchmark starts (RUNNING while it works) and
ended after it: FINISHED, FAILED (an exception, named in ``aligntune.failure``)
or KILLED (Ctrl-C). What it holds:

* headline metrics, four per aligner x regime (:data:`HEADLINE`), named
  ``<statistic>/<algorithm>/<regime>`` (e.g. ``success_pct/fix_grad/HS-H``; MLflow's
  chart view groups them in one section per statistic): success rate in %, mean
  alignment time in a.u., expected seconds per die (:func:`tuner.eval.cost.expected_cost`,
  60 s per failure) and the data-profile score. Nothing constant per run (run
  counts, error counts) is a metric; NaN values (a regime without score bounds) are left out;
* the full tables as MLflow tables (``tables/headline.json``, ``tables/summary.json``,
  ``tables/expected_cost.json``: the artifact view shows them as sortable tables),
  with the interval bounds named ``*_ci95_low``/``*_ci95_high``;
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


def headline_metrics(table: pd.DataFrame) -> dict[str, float]:
    """``<statistic>/<algorithm>/<regime>`` -> value of each :data:`HEADLINE` statistic (no NaN)."""
    import math

    out = {}
    for row in table.to_dict("records"):
        for statistic in HEADLINE:
            value = row.get(statistic)
            if value is not None and math.isfinite(float(value)):
                out[f"{statistic}/{row['algorithm']}/{row['regime']}"] = float(value)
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
        self.tracker._log_batch(self.run_id, {}, headline_metrics(headline), {})
        tables = {"headline": headline.round(4),  # the metrics keep every digit
                  "summary": summary.rename(columns=_TABLE_NAMES),
                  "expected_cost": cost_table(results).rename(columns=_TABLE_NAMES)}
        with tracking_errors(self.tracker.tracking_uri):
            for name, table in tables.items():
                self.tracker.client.log_table(self.run_id, data=table,
                                              artifact_file=f"tables/{name}.json")
        self.tracker.log_artifact(self.run_id, Path(out_dir))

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
