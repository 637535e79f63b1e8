"""Atomic file writes for the harness (the implementation lives in :mod:`algorithms.files`)."""

from __future__ import annotations

from algorithms.files import atomic_write, atomic_write_text

__all__ = ["atomic_write", "atomic_write_text"]
