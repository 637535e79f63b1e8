"""The exception tree shared by the controller code and the tuning harness.

Every error that aligntune raises on purpose derives from :class:`AligntuneError`,
so a caller (the CLI, a production controller) can catch one type and print a
single clear line. Messages name the offending value and what was expected.
"""

from __future__ import annotations


class AligntuneError(Exception):
    """Root of every error aligntune raises on purpose."""


class AlignmentError(AligntuneError):
    """An aligner could not complete its search (bad state, bad parameters)."""


class StageLimitError(AlignmentError):
    """A move was commanded outside the stage's travel range."""


class StageFaultError(AlignmentError):
    """The stage returned something physically impossible (NaN, inf, negative power)."""


class ConfigError(AligntuneError, ValueError):
    """An aligner configuration (parameters or exported file) failed validation."""


class GPFitError(AligntuneError, RuntimeError):
    """The closed-form fit could not run (a covariance not positive definite, a failed search)."""


class BotorchCompatError(AligntuneError, RuntimeError):
    """The installed BoTorch no longer has a private function aligntune relies on."""


class BotorchCompatWarning(UserWarning):
    """A private-API check failed: the BO aligners use BoTorch's own (slower) path instead."""


class GarbledAnswerError(AligntuneError, ValueError):
    """An instrument answer that does not parse or lies out of range (the VISA stage retries it)."""


class PlanComplete(Exception):
    """The planning stage has recorded enough moves (caught by ``plan_first_moves``)."""
