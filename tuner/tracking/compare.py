"""``aligntune compare``: the best tuned run per aligner x regime beside its paper default."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from tuner.tracking import tags as T
from tuner.tracking.names import read_metric
from tuner.tracking.tracker import open_client, tracking_errors
from tuner.tracking.uris import check_tracking_uri, resolve_tracking_uri, sqlite_path

if TYPE_CHECKING:
    import pandas as pd
    from mlflow import MlflowClient
    from mlflow.entities import Run

COMPARE_COLUMNS = [
    "algorithm", "regime", "study", "objective", "baseline_objective",
    "success_rate", "baseline_success_rate", "median_time_s", "baseline_median_time_s",
    "mean_steps", "baseline_mean_steps", "heldout_score", "baseline_heldout_score", "run_id",
    "expected_s_per_die", "baseline_expected_s_per_die",
    "heldout_expected_s_per_die", "baseline_heldout_expected_s_per_die",
    "success_ci95_low", "baseline_success_ci95_low",
    "heldout_success_rate", "baseline_heldout_success_rate",
    "heldout_success_ci95_low", "baseline_heldout_success_ci95_low",
    "optimism_s_per_die",
]  # fmt: skip
_COMPARED_METRICS = ("objective", "success_rate", "median_time_s", "mean_steps", "heldout_score",
                     "expected_s_per_die", "heldout_expected_s_per_die", "success_ci95_low",
                     "heldout_success_rate", "heldout_success_ci95_low")
#: Printed under the table: the best run's training figures are the optimistic ones.
WINNERS_CURSE = ("the best run won on the training scans, so its training columns are "
                 "optimistic (winner's curse; optimism_s_per_die = held-out minus training "
                 "expected s/die); believe the heldout_ columns")


def compare_runs(tracking_uri: str | None) -> pd.DataFrame:
    """Best tuned trial beside the paper-default trial, per algorithm x regime x study.

    Reads every trial run (``aligntune.kind=trial``, ``aligntune.state=COMPLETE``)
    of every experiment; the best is chosen by the study's objective metric (the
    ``objective`` column: the metric tagged ``aligntune.objective_metric``, e.g.
    ``expected_s_per_die``; ``train_score`` for runs without the tag, ``objective``
    for the oldest) in its direction (``aligntune.direction``, ``maximize`` unless
    tagged ``minimize``); the baseline is the study's trial tagged
    ``aligntune.paper_default=true`` (NaN columns when there is none).
    ``optimism_s_per_die`` is the best run's held-out minus training expected
    seconds per die: how much its training figure flattered it.

    Returns:
        Frame with :data:`COMPARE_COLUMNS`; empty when the store holds no trials.
    """
    import pandas as pd

    uri = resolve_tracking_uri(tracking_uri)
    check_tracking_uri(uri)  # a missing folder or an unreachable server is an error
    path = sqlite_path(uri)
    if path is not None and not path.exists():  # a store never written to: nothing to compare
        return pd.DataFrame(columns=COMPARE_COLUMNS)
    client = open_client(uri)
    with tracking_errors(uri):
        trials = _search_all(
            client, f"tags.`{T.KIND}` = 'trial' and tags.`{T.STATE}` = 'COMPLETE'"
        )
        parents = {r.info.run_id: r for r in _search_all(client, f"tags.`{T.KIND}` = 'study'")}
    rows = [_trial_row(run, parents.get(run.data.tags.get(T.PARENT, ""))) for run in trials]
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=COMPARE_COLUMNS)
    best = [_compare_group(group) for _, group in frame.groupby(["algorithm", "regime", "study"])]
    return _ordered(pd.DataFrame(best, columns=COMPARE_COLUMNS))


def _search_all(client: MlflowClient, filter_string: str) -> list[Run]:
    experiment_ids = [e.experiment_id for e in _paged(client.search_experiments)]
    if not experiment_ids:
        return []
    return _paged(client.search_runs, experiment_ids=experiment_ids, filter_string=filter_string)


def _paged(method: Any, **kwargs: Any) -> list[Any]:
    items, token = [], None
    while True:
        page = method(page_token=token, **kwargs)
        items.extend(page)
        token = page.token
        if not token:
            return items


def _trial_row(run: Run, parent: Run | None) -> dict[str, Any]:
    tags, parent_tags = run.data.tags, parent.data.tags if parent else {}

    def tag(key: str, default: str) -> str:
        return tags.get(key) or parent_tags.get(key) or default

    parent_id = tags.get(T.PARENT, "")
    study = tag(T.STUDY, parent.info.run_name if parent and parent.info.run_name else parent_id)
    return {
        "algorithm": tag(T.ALGORITHM, "unknown"),
        "regime": tag(T.REGIME, "unknown"),
        "study": study,
        "minimize": tag(T.DIRECTION, "maximize").lower() == "minimize",
        "paper_default": tags.get(T.PAPER_DEFAULT, "").lower() == "true",
        "run_id": run.info.run_id,
        **{m: read_metric(run.data.metrics, m, math.nan) for m in _COMPARED_METRICS},
        # the study's objective metric (tagged since expected_s; older runs: train_score)
        "objective": read_metric(run.data.metrics, tag(T.OBJECTIVE_METRIC, "train_score"),
                                 math.nan),
    }


def _compare_group(group: pd.DataFrame) -> dict[str, Any]:
    scored = group.dropna(subset=["objective"])
    scored = scored if not scored.empty else group
    minimize = bool(group["minimize"].iloc[0])
    best = scored.sort_values("objective", ascending=minimize, kind="stable").iloc[0]
    baselines = group[group["paper_default"]]
    base = baselines.iloc[0] if not baselines.empty else None
    row = {key: best[key] for key in ("algorithm", "regime", "study", "run_id")}
    for metric in _COMPARED_METRICS:
        row[metric] = best[metric]
        row[f"baseline_{metric}"] = base[metric] if base is not None else math.nan
    row["optimism_s_per_die"] = best["heldout_expected_s_per_die"] - best["expected_s_per_die"]
    return row


def _ordered(frame: pd.DataFrame) -> pd.DataFrame:
    from tuner.eval.profiles import order_algorithms, order_regimes

    rank_a = {n: i for i, n in enumerate(order_algorithms(frame["algorithm"]))}
    rank_r = {n: i for i, n in enumerate(order_regimes(frame["regime"]))}
    ranks = {"algorithm": rank_a, "regime": rank_r}
    frame = frame.sort_values(
        ["algorithm", "regime", "study"],
        key=lambda col: col.map(ranks[col.name]) if col.name in ranks else col,
    )
    return frame.reset_index(drop=True)
