"""Optuna samplers and pruners by name, and the seeds of the processes that share a study."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np
import optuna

from tuner.errors import StudyError

SAMPLERS = ("tpe", "gp", "cmaes", "random", "nsga2")


PRUNERS = ("median", "halving", "none")


def check_choice(what: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise StudyError(f"unknown {what} {value!r}; expected one of {', '.join(choices)}")


def check_sampler(name: str, multi_objective: bool) -> None:
    """Refuse an unknown sampler, and a single-objective one on several objectives."""
    check_choice("sampler", name, SAMPLERS)
    if name == "cmaes" and multi_objective:
        raise StudyError("sampler 'cmaes' is single-objective; expected tpe, gp, random or nsga2")


def process_seed(seed: int, salt: int = 0) -> int:
    """A sampler seed for a process joining an existing study.

    Only the process that creates a study seeds its sampler with ``seed``
    itself (a fresh study is reproducible). Resumes, concurrent invocations and
    worker processes mix in their pid and the clock, so two of them with the
    same ``--seed`` do not propose the same parameters.
    """
    entropy = [seed, salt, os.getpid(), time.time_ns()]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def make_sampler(name: str, seed: int, multi_objective: bool) -> optuna.samplers.BaseSampler:
    """The Optuna sampler called ``name``, seeded."""
    check_sampler(name, multi_objective)
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)
    if name == "gp":
        return optuna.samplers.GPSampler(seed=seed)
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if name == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed)
    return optuna.samplers.RandomSampler(seed=seed)


def make_pruner(name: str) -> optuna.pruners.BasePruner:
    """The pruner called ``name``: the median rule waits for 5 complete trials."""
    check_choice("pruner", name, PRUNERS)
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=0)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    return optuna.pruners.NopPruner()
