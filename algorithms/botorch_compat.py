"""The one place aligntune touches BoTorch's private API, checked against the pinned version.

Two private pieces are used, both for speed, neither changing a number:

* ``botorch.acquisition.analytic._ei_helper`` / ``_log_ei_helper``: the
  numerically careful ``phi(u) + u Phi(u)`` and its logarithm that BoTorch's
  ``ExpectedImprovement`` / ``LogExpectedImprovement`` evaluate. The BO aligners
  score EI on a candidate grid from a closed-form posterior and must give
  BoTorch's exact values (tested).
* ``botorch.optim.utils.timeout.threadpool_limits``: BoTorch wraps each
  L-BFGS-B call of a GP fit in ``threadpool_limits(1, "blas")``, which scans
  the process's loaded libraries every time (its cost: ``docs/bo_speed.md``).
  :func:`patch_threadpool_limits` swaps in one that reuses a controller found
  once; the limit itself is applied as before.

:func:`check_private_api` verifies both still have the shape relied on and
raises :class:`BotorchCompatError` naming what changed; the test suite calls it
(``tests/algorithms/test_botorch_compat.py``), so an upgrade of the pinned
BoTorch fails there with that message instead of deep inside a BO run.
:func:`closed_form_supported` runs it and :func:`algorithms.gp.model_spec` when
the first BO aligner is built: if either fails, one warning says so and the BO
aligners take BoTorch's own path (``fit_gpytorch_mll`` and its
``ExpectedImprovement``) instead of failing every run.
"""

from __future__ import annotations

import inspect
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import lru_cache

import torch
from botorch.acquisition import analytic as _analytic
from botorch.optim.utils import timeout as _timeout
from gpytorch import settings as gpytorch_settings
from threadpoolctl import ThreadpoolController

from algorithms.errors import AligntuneError, BotorchCompatError, BotorchCompatWarning


def ei_helper(u: torch.Tensor) -> torch.Tensor:
    """``phi(u) + u Phi(u)``: EI of a unit Gaussian at standardized improvement ``u``.

    Args:
        u: ``(mean - best_f) / sigma`` (dimensionless).

    Returns:
        EI / sigma, same shape as ``u``.
    """
    return _analytic._ei_helper(u)


def log_ei_helper(u: torch.Tensor) -> torch.Tensor:
    """``log(phi(u) + u Phi(u))``, accurate far into the tail (BoTorch's LogEI)."""
    return _analytic._log_ei_helper(u)


@lru_cache(maxsize=1)
def _threadpool_controller() -> ThreadpoolController:
    """One controller of the process's thread pools (BLAS, OpenMP), found once."""
    return ThreadpoolController()


def cached_threadpool_limits(limits: int | None = None, user_api: str | None = None) -> object:
    """``threadpoolctl.threadpool_limits`` on the controller found once."""
    return _threadpool_controller().limit(limits=limits, user_api=user_api)


def lean_threadpool_limits(limits: int | None = None, user_api: str | None = None) -> object:
    """What :func:`patch_threadpool_limits` installs.

    Calls :func:`cached_threadpool_limits`, looked up at each call.
    """
    return cached_threadpool_limits(limits, user_api)


def patch_threadpool_limits(
    replacement: Callable[..., object] | None = None,
) -> Callable[[], None]:
    """Make BoTorch's fits use ``replacement`` (default :func:`lean_threadpool_limits`).

    Returns:
        A function that restores the original.
    """
    original = _timeout.threadpool_limits
    _timeout.threadpool_limits = replacement or lean_threadpool_limits

    def restore() -> None:
        _timeout.threadpool_limits = original

    return restore


def current_threadpool_limits() -> Callable[..., object]:
    """What BoTorch's fits call to limit BLAS threads right now."""
    return _timeout.threadpool_limits


def check_private_api() -> None:
    """Check the private BoTorch API used here still has the expected shape.

    Raises:
        BotorchCompatError: a function is missing, takes other arguments, or
            gives other numbers than the closed forms it must compute.
    """
    import botorch

    version = botorch.__version__
    for name in ("_ei_helper", "_log_ei_helper"):
        function = getattr(_analytic, name, None)
        if not callable(function):
            raise BotorchCompatError(
                f"botorch {version}: botorch.acquisition.analytic.{name} is gone; "
                "algorithms/botorch_compat.py must compute EI another way"
            )
        if len(inspect.signature(function).parameters) != 1:
            raise BotorchCompatError(
                f"botorch {version}: {name}{inspect.signature(function)} no longer takes "
                "one tensor u; expected _ei_helper(u)"
            )
    u = torch.tensor([-3.0, 0.0, 1.5], dtype=torch.float64)
    normal = torch.distributions.Normal(0.0, 1.0)
    expected = normal.log_prob(u).exp() + u * normal.cdf(u)
    if not torch.allclose(ei_helper(u), expected, rtol=1e-10, atol=0.0):
        raise BotorchCompatError(
            f"botorch {version}: _ei_helper(u) no longer equals phi(u) + u Phi(u) "
            f"(got {ei_helper(u).tolist()}, expected {expected.tolist()})"
        )
    if not torch.allclose(log_ei_helper(u), expected.log(), rtol=1e-10, atol=0.0):
        raise BotorchCompatError(
            f"botorch {version}: _log_ei_helper(u) no longer equals log(phi(u) + u Phi(u))"
        )
    limits = getattr(_timeout, "threadpool_limits", None)
    if not callable(limits):
        raise BotorchCompatError(
            f"botorch {version}: botorch.optim.utils.timeout.threadpool_limits is gone; "
            "the BLAS-limit patch of lean_fitting must follow BoTorch's fit loop"
        )
    source = inspect.getsource(_timeout)
    if "threadpool_limits(" not in source:
        raise BotorchCompatError(
            f"botorch {version}: botorch.optim.utils.timeout no longer calls "
            "threadpool_limits(...); patching it would change nothing"
        )


#: What a failing check may raise: its own errors, or a private attribute gone or changed.
_CHECK_FAILURES = (AligntuneError, AttributeError, TypeError, ImportError)


@lru_cache(maxsize=1)
def closed_form_supported() -> bool:
    """Whether the fast path may run: both private-API checks pass (run once a process).

    The checks are :func:`check_private_api` (BoTorch's EI helpers and BLAS
    limit hook) and :func:`algorithms.gp.model_spec` (BoTorch's default
    ``SingleTaskGP`` is the model :mod:`algorithms.gp` computes in closed form).
    A failure emits one :class:`~algorithms.errors.BotorchCompatWarning` naming it.

    Returns:
        True when the closed-form fit, grid posterior and EI helpers may be used;
        False when the BO aligners must use BoTorch's public fit and acquisition.
    """
    from algorithms import gp

    try:
        check_private_api()
        gp.model_spec()
    except _CHECK_FAILURES as error:
        warnings.warn(
            f"{error}; the BO aligners fall back to BoTorch's own fit_gpytorch_mll and "
            "ExpectedImprovement (the same model, slower)",
            BotorchCompatWarning,
            stacklevel=2,
        )
        return False
    return True


class _LeanFitting:
    """Process-wide switch behind :func:`lean_fitting`, counted so threads may overlap.

    The first fit to enter turns the settings on, the last to leave restores
    them, under a lock: two threads fitting at once can neither restore too
    early nor leave the settings on for good.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth = 0
        self._restore: list[Callable[[], None]] = []

    def enter(self) -> None:
        with self._lock:
            if self._depth == 0:
                validate = torch.distributions.Distribution._validate_args
                debug = gpytorch_settings.debug(False)
                torch.distributions.Distribution.set_default_validate_args(False)
                restore_limits = patch_threadpool_limits()
                debug.__enter__()
                self._restore = [
                    lambda: debug.__exit__(None, None, None),
                    restore_limits,
                    lambda: torch.distributions.Distribution.set_default_validate_args(validate),
                ]
            self._depth += 1

    def exit(self) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0:
                for undo in self._restore:
                    undo()
                self._restore = []


_LEAN = _LeanFitting()


@contextmanager
def lean_fitting() -> Iterator[None]:
    """Cut per-fit overheads of the BoTorch / GPyTorch stack; the numbers are unchanged.

    * ``torch.distributions`` argument validation is off for the distributions
      made inside (the GP's priors and each marginal-likelihood evaluation's
      normal): our inputs are finite by construction (the stage checks them),
      and the checks are a measurable share of a warm-started fit.
    * BoTorch's ``threadpool_limits(1, "blas")`` around each L-BFGS-B call
      uses one controller found once (:func:`patch_threadpool_limits`).
    * GPyTorch's ``settings.debug`` shape checks (on inputs we build) are off.

    These are process-wide settings: while any thread is inside, other
    threads' BoTorch / GPyTorch code runs with them too. All are restored when
    the last one leaves. The trace is identical with or without (tested).
    """
    _LEAN.enter()
    try:
        yield
    finally:
        _LEAN.exit()
