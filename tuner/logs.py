"""aligntune's logging: one stderr handler for ``algorithms.*`` and ``tuner.*``, and the
level a spawned worker process inherits.

Spawned processes (tune workers, the local executor's pool) start with logging
unconfigured; the parent hands them :func:`inherited_level` and they call
:func:`configure_logging` with it, so ``--log-level`` reaches them too.
"""

from __future__ import annotations

import logging
import sys

#: The loggers ``--log-level`` sets; other libraries stay at WARNING.
OWN_LOGGERS = ("algorithms", "tuner")


def _our_handler() -> logging.Handler | None:
    return next((h for h in logging.getLogger().handlers if getattr(h, "aligntune", False)),
                None)


def configure_logging(level: str) -> None:
    """Log aligntune's own records (``algorithms.*``, ``tuner.*``) at ``level`` on stderr.

    Other libraries stay at WARNING. Calling it again only changes the level.
    """
    root = logging.getLogger()
    if _our_handler() is None:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("aligntune: %(levelname)s: %(name)s: %(message)s"))
        handler.aligntune = True  # type: ignore[attr-defined]
        root.addHandler(handler)
    if root.level == logging.NOTSET or root.level < logging.WARNING:
        root.setLevel(logging.WARNING)
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(level)


def inherited_level() -> str | None:
    """The level :func:`configure_logging` set in this process (None: it was not called).

    What a parent passes to the processes it spawns.
    """
    if _our_handler() is None:
        return None
    return logging.getLevelName(logging.getLogger("tuner").getEffectiveLevel())


def inherit_logging(level: str | None) -> None:
    """In a spawned process: the parent's :func:`inherited_level` (None: leave logging alone)."""
    if level is not None:
        configure_logging(level)
