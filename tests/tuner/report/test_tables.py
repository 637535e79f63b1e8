"""Tests of tuner.report.tables: the paper-layout markdown beside the paper's figures."""

from __future__ import annotations

import sys
from pathlib import Path

# _tiny lives beside the profile tests (tests/tuner/eval); importable when this file runs alone.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "eval"))
from test_profiles import _tiny  # noqa: E402

from tuner.eval.profiles import summary_table
from tuner.report.benchmark import paper_tables
from tuner.report.tables import paper_tables_markdown


def test_paper_tables_markdown_layout() -> None:
    text = paper_tables_markdown(summary_table(_tiny()))
    assert "| Algorithm | HS-H | HS-NH | LS-H | LS-NH |" in text
    assert "| Cross Scan | 20.0 | - | - | - |" in text
    assert "Fix-Grad" in text
    for table in ("Table 2", "Table 3", "Table 3s", "Table 4", "Table 5"):
        assert f"### {table}." in text
    assert "50.0 [" in text  # success with its interval


def test_paper_cells() -> None:
    paper = paper_tables()
    summary = summary_table(_tiny())
    text = paper_tables_markdown(summary, paper)
    assert "| Cross Scan | 20.0 (75.6) | - (75.6) |" in text
    assert "Ref-Coarse+Fine" in text


def _with_beyond_paper():
    """``_tiny`` plus a copy of its cross rows renamed peak_fit (beyond the paper)."""
    import pandas as pd

    tiny = _tiny()
    extra = tiny[tiny["algorithm"] == "cross"].assign(algorithm="peak_fit")
    return pd.concat([extra, tiny], ignore_index=True)


def test_beyond_paper_rows_are_marked_and_follow_the_paper_seven() -> None:
    text = paper_tables_markdown(summary_table(_with_beyond_paper()), paper_tables())
    table2 = text.split("### Table 3.")[0]
    labels = [line.split(" | ")[0].lstrip("| ") for line in table2.splitlines()
              if line.startswith("| ") and not line.startswith("| Algorithm")]
    # the paper's seven in the paper's order, then the beyond-paper aligner
    assert labels == ["Ref-Coarse", "Ref-Coarse+Fine", "Cross Scan", "Local BO",
                      "Global BO", "Var-Grad", "Fix-Grad", "Peak-Fit †"]
    # same figures as cross (20.0 mean steps in HS-H), no paper figure: (—)
    assert "| Peak-Fit † | 20.0 (—) | - (—) | - (—) | - (—) |" in text
    # tables without a paper column carry the mark but no (—)
    table3s = text.split("### Table 3s.")[1].split("### Table 4.")[0]
    assert "| Peak-Fit † |" in table3s and "—" not in table3s.split("Peak-Fit †")[1]
    assert text.rstrip().endswith("the paper has no figure for it.")


def test_paper_only_summary_has_no_beyond_note() -> None:
    text = paper_tables_markdown(summary_table(_tiny()), paper_tables())
    assert "†" not in text and "(—)" not in text and "beyond the paper" not in text
