"""The paper's Tables 2-5 in markdown, our figures beside the paper's."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pandas as pd

from tuner.eval.profiles import (
    PAPER_ORDER,
    REGIME_ORDER,
    display_name,
    order_algorithms,
    order_regimes,
)
from tuner.eval.regimes import PAPER_REGIMES

#: Mark after the name of an aligner beyond the paper's seven.
BEYOND_MARK = "†"
#: Stands for the paper's figure where the paper has none (a beyond-paper aligner).
NO_PAPER_FIGURE = "—"
#: The note under the tables explaining both marks.
BEYOND_NOTE = (
    f"{BEYOND_MARK} beyond the paper: aligntune's own aligner; "
    f"({NO_PAPER_FIGURE}) the paper has no figure for it."
)

#: Markdown sections: title, summary column, number format, paper table (or None).
_SECTIONS: tuple[tuple[str, str, str, str | None], ...] = (
    ("Table 2. Average number of measurement steps", "mean_steps", "{:.1f}", "table2_steps"),
    ("Table 3. Average total alignment time (a.u.)", "mean_time_au", "{:.2f}", "table3_time_au"),
    ("Table 3s. Average total alignment time (s)", "mean_time_s", "{:.3g}", None),
    ("Table 4. Average final power coupling (% of maximum)", "mean_accuracy_pct", "{:.1f}",
     "table4_accuracy_pct"),
    ("Table 5. Success rate (%) [95 % exact interval, scans as clusters]", "success_pct", "{:.1f}",
     "table5_success_pct"),
    ("Score (log-time area under the data profile, 0-1)", "score", "{:.3f}", None),
)


def _markdown_grid(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def _fmt(value: float, fmt: str) -> str:
    return "-" if value is None or not math.isfinite(value) else fmt.format(value)


def _paper_value(
    paper: Mapping[str, Any] | None, table: str, algorithm: str, regime: str
) -> float | None:
    if paper is None or table not in paper or algorithm not in paper[table]:
        return None
    regimes = list(paper.get("regimes", REGIME_ORDER))
    if regime not in regimes:
        return None
    return float(paper[table][algorithm][regimes.index(regime)])


def is_beyond_paper(algorithm: str) -> bool:
    """True for an aligner outside the paper's seven (no ``paper_order``)."""
    return algorithm not in PAPER_ORDER


def row_label(algorithm: str) -> str:
    """The table's name for ``algorithm``: its display name, ``†`` if beyond the paper."""
    name = display_name(algorithm)
    return f"{name} {BEYOND_MARK}" if is_beyond_paper(algorithm) else name


def _cell(
    row: pd.Series | None, column: str, fmt: str, paper_value: float | None,
    interval: bool = False, no_paper: bool = False,
) -> str:
    text = "-" if row is None else _fmt(float(row[column]), fmt)
    if row is not None and interval:
        low = _fmt(float(row["success_low_pct"]), fmt)
        high = _fmt(float(row["success_high_pct"]), fmt)
        text += f" [{low}, {high}]"
    if paper_value is not None:
        text += f" ({_fmt(paper_value, fmt)})"
    elif no_paper:
        text += f" ({NO_PAPER_FIGURE})"
    return text


def _table(
    summary: pd.DataFrame, column: str, fmt: str, table: str | None,
    paper: Mapping[str, Any] | None, interval: bool = False,
) -> str:
    regimes = order_regimes([*PAPER_REGIMES, *summary["regime"]])
    index = summary.set_index(["algorithm", "regime"])
    names = list(summary["algorithm"])
    if paper is not None and table in paper:
        names += list(paper[table])
    algorithms = order_algorithms(names)
    beside_paper = paper is not None and table is not None
    body = []
    for algorithm in algorithms:
        cells = [row_label(algorithm)]
        no_paper = beside_paper and is_beyond_paper(algorithm)
        for regime in regimes:
            row = index.loc[(algorithm, regime)] if (algorithm, regime) in index.index else None
            ref = _paper_value(paper, table, algorithm, regime) if table else None
            cells.append(_cell(row, column, fmt, ref, interval, no_paper))
        body.append(cells)
    return _markdown_grid(["Algorithm", *regimes], body)


def paper_tables_markdown(
    summary: pd.DataFrame, paper: Mapping[str, Any] | None = None
) -> str:
    """Markdown tables in the layout of the paper's Tables 2-5.

    Rows are the algorithms under the paper's display names, columns the regimes
    HS-H, HS-NH, LS-H, LS-NH. With ``paper`` (the dict of ``paper_tables.json``)
    each cell reads ``ours (paper)`` and the paper's algorithms appear even when
    our summary lacks them; a missing figure is ``-``. Rows follow the paper's
    order (``paper_order``), then the aligners beyond the paper, whose names
    carry ``†`` and whose paper figure reads ``(—)``; a note under the tables
    says so when any such row is present.

    Args:
        summary: output of :func:`summary_table`.
        paper: the paper's tables, or None for our figures alone.

    Returns:
        The markdown text: Table 2 (mean steps), Table 3 (mean time, a.u.),
        Table 3s (mean time, seconds), Table 4 (accuracy, %), Table 5 (success, %,
        with its exact 95 % interval, scans as clusters) and the score.
    """
    suffix = " — ours (paper)" if paper is not None else ""
    parts = []
    for title, column, fmt, table in _SECTIONS:
        heading = f"### {title}{suffix if table else ''}"
        interval = column == "success_pct"
        parts.append(f"{heading}\n\n" + _table(summary, column, fmt, table, paper, interval))
    if any(is_beyond_paper(name) for name in summary["algorithm"]):
        parts.append(BEYOND_NOTE)
    return "\n\n".join(parts) + "\n"


def cost_markdown(cost: pd.DataFrame) -> str:
    """The "Expected seconds per die" table: one row per aligner x regime.

    Args:
        cost: output of :func:`tuner.eval.cost.cost_table`.

    Returns:
        A markdown section: success on lit windows with its 95 % interval, mean
        time, expected seconds per die with its 95 % interval resampling scans, the same
        in a.u., the detected and undetected failures, and the windows by class.
    """
    if cost.empty:
        return ""
    failure_cost_s = float(cost["failure_cost_s"].iloc[0])
    escape_cost_s = float(cost["escape_cost_s"].iloc[0])
    body = [
        [
            display_name(row["algorithm"]),
            str(row["regime"]),
            f"{_fmt(100 * row['success_rate'], '{:.1f}')} "
            f"[{_fmt(100 * row['success_low'], '{:.1f}')}, "
            f"{_fmt(100 * row['success_high'], '{:.1f}')}]",
            _fmt(row["mean_time_s"], "{:.3g}"),
            f"{_fmt(row['expected_s_per_die'], '{:.3g}')} [{_fmt(row['expected_s_low'], '{:.3g}')}"
            f", {_fmt(row['expected_s_high'], '{:.3g}')}]",
            _fmt(row["expected_au_per_die"], "{:.3g}"),
            f"{int(row['n_detected'])} / {int(row['n_undetected'])}",
            f"{int(row['n_lit'])} / {int(row['n_dark'])} / {int(row['n_ambiguous'])}",
        ]
        for _, row in cost.iterrows()
    ]
    header = ["Algorithm", "Regime", "success % on lit [95 % CI]", "mean time (s)",
              "expected s/die [95 % CI]", "expected a.u./die", "failures detected / undetected",
              "windows lit / dark / ambiguous"]
    return (f"### Expected seconds per die (mean time + {failure_cost_s:g} s per detected "
            f"failure + {escape_cost_s:g} s per undetected one)\n\n"
            + _markdown_grid(header, body) + "\n")
