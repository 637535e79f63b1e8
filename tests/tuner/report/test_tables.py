"""Tests of tuner.report.tables: the paper-layout markdown beside the paper's figures."""

from __future__ import annotations

from test_profiles import _tiny

from tuner.report.benchmark import paper_tables
from tuner.eval.profiles import summary_table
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
