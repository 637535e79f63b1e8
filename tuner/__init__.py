"""The tuning harness. A worker process that imports it dies with its parent."""

from tuner.eval.lifeline import guard_spawned_child as _guard_spawned_child

_guard_spawned_child()
