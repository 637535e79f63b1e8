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


@pytest.fixture
def failing_check(monkeypatch):
    """The private-API check fails (as after a BoTorch upgrade) for one test; the cache is reset."""

    def broken() -> None:
        raise BotorchCompatError("botorch 9.9: _ei_helper is gone")

    monkeypatch.setattr(botorch_compat, "check_private_api", broken)
    botorch_compat.closed_form_supported.cache_clear()
    yield
    botorch_compat.closed_form_supported.cache_clear()


def _closed_form_forbidden(*args, **kwargs):
    raise AssertionError("the closed-form path ran after a failed check")


@pytest.mark.parametrize("name", [
    "local_bo",
    pytest.param("global_bo", marks=pytest.mark.slow),
    pytest.param("cost_aware_bo", marks=pytest.mark.slow),
])
def test_a_failed_check_falls_back_to_botorch_with_one_warning(
    failing_check, monkeypatch, gaussian_stage_factory, name
) -> None:
    from algorithms import bo_surrogate, gp
    from algorithms.base import make_aligner
    from algorithms.errors import BotorchCompatWarning

    monkeypatch.setattr(gp, "fit", _closed_form_forbidden)
    monkeypatch.setattr(bo_surrogate, "ei_helper", _closed_form_forbidden)
    with pytest.warns(BotorchCompatWarning) as records:
        first = make_aligner(name, {"max_iterations": 6})
        second = make_aligner(name, {"max_iterations": 6})
    assert len([r for r in records if r.category is BotorchCompatWarning]) == 1
    assert "_ei_helper is gone" in str(records[0].message)
    assert "fall back to BoTorch's own fit_gpytorch_mll" in str(records[0].message)
    stage = gaussian_stage_factory(47.0, 71.0)
    trace = first.run(stage, seed=0)
    assert 0 < trace.steps <= first.max_steps()
    assert second.run(gaussian_stage_factory(47.0, 71.0), seed=0).moves_v == trace.moves_v


def test_a_failed_model_spec_check_falls_back_too(monkeypatch) -> None:
    from algorithms import gp
    from algorithms.errors import BotorchCompatWarning, GPFitError

    def changed():
        raise GPFitError("BoTorch's default SingleTaskGP is no longer an ARD RBF kernel")

    monkeypatch.setattr(gp, "model_spec", changed)
    botorch_compat.closed_form_supported.cache_clear()
    try:
        with pytest.warns(BotorchCompatWarning, match="no longer an ARD RBF kernel"):
            assert botorch_compat.closed_form_supported() is False
    finally:
        botorch_compat.closed_form_supported.cache_clear()


def test_the_pinned_stack_passes_both_checks() -> None:
    botorch_compat.closed_form_supported.cache_clear()
    assert botorch_compat.closed_form_supported() is True


def test_the_exceptions_live_in_the_errors_module_and_stay_importable() -> None:
    from algorithms import errors, gp

    assert gp.GPFitError is errors.GPFitError
    assert botorch_compat.BotorchCompatError is errors.BotorchCompatError
