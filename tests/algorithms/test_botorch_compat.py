"""BoTorch's private API used by aligntune still has the shape relied on (pinned version)."""

from __future__ import annotations

import pytest
import torch

from algorithms import botorch_compat
from algorithms.botorch_compat import BotorchCompatError, check_private_api


def test_the_pinned_botorch_has_the_private_api_relied_on() -> None:
    check_private_api()  # raises BotorchCompatError naming what changed


def test_a_missing_ei_helper_fails_with_a_clear_message(monkeypatch) -> None:
    monkeypatch.delattr(botorch_compat._analytic, "_ei_helper")
    with pytest.raises(BotorchCompatError, match=r"_ei_helper is gone"):
        check_private_api()


def test_an_ei_helper_with_other_numbers_fails_with_a_clear_message(monkeypatch) -> None:
    monkeypatch.setattr(botorch_compat._analytic, "_ei_helper", lambda u: torch.zeros_like(u))
    with pytest.raises(BotorchCompatError, match=r"phi\(u\) \+ u Phi\(u\)"):
        check_private_api()


def test_a_missing_threadpool_hook_fails_with_a_clear_message(monkeypatch) -> None:
    monkeypatch.delattr(botorch_compat._timeout, "threadpool_limits")
    with pytest.raises(BotorchCompatError, match=r"threadpool_limits is gone"):
        check_private_api()


def test_patch_threadpool_limits_restores_the_original() -> None:
    original = botorch_compat.current_threadpool_limits()
    restore = botorch_compat.patch_threadpool_limits()
    assert botorch_compat.current_threadpool_limits() is botorch_compat.lean_threadpool_limits
    restore()
    assert botorch_compat.current_threadpool_limits() is original


def test_the_default_single_task_gp_is_the_model_algorithms_gp_computes() -> None:
    from algorithms import gp

    spec = gp.model_spec()  # raises GPFitError naming the change otherwise
    assert spec.noise_floor > 0 and spec.lengthscale_floor > 0
