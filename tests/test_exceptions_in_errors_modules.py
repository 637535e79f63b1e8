"""Exceptions are defined only in the ``errors`` modules of ``algorithms``, ``search_spaces``
and ``tuner``.

A class counts as an exception when one of its bases is a built-in exception or
warning, or an exception class of an ``errors`` module (found by reading those
modules, so a subclass of ``StudyError`` is caught as well as one of ``Exception``).
"""

from __future__ import annotations

import ast
import builtins
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("algorithms", "search_spaces", "tuner")
BUILTIN_EXCEPTIONS = {name for name, value in vars(builtins).items()
                      if isinstance(value, type) and issubclass(value, BaseException)}


def _classes(path: Path) -> list[ast.ClassDef]:
    tree = ast.parse(path.read_text())
    return [node for node in ast.walk(tree) if isinstance(node, ast.ClassDef)]


def _base_names(node: ast.ClassDef) -> set[str]:
    """``Error`` of ``Error`` and of ``module.Error``."""
    return {ast.unparse(base).rsplit(".", 1)[-1] for base in node.bases}


def exception_names() -> set[str]:
    """The built-in exceptions and every class defined in an ``errors`` module."""
    names = set(BUILTIN_EXCEPTIONS)
    for package in PACKAGES:
        for path in (ROOT / package).rglob("errors.py"):
            names |= {node.name for node in _classes(path)}
    return names


def test_exceptions_live_in_errors_modules() -> None:
    known = exception_names()
    stray = [f"{path.relative_to(ROOT)}: class {node.name}"
             for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
             if path.name != "errors.py"
             for node in _classes(path) if _base_names(node) & known]
    assert not stray, "exception classes outside the errors modules:\n" + "\n".join(stray)


def test_the_check_sees_an_exception_subclass(tmp_path: Path) -> None:
    path = tmp_path / "m.py"
    path.write_text("from tuner.errors import StudyError\n\n"
                    "class Local(StudyError):\n    pass\n\nclass Plain:\n    pass\n")
    assert [n.name for n in _classes(path) if _base_names(n) & exception_names()] == ["Local"]
