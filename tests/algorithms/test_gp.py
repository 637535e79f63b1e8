"""The closed-form GP (algorithms.gp) is BoTorch's SingleTaskGP: same objective, fit, posterior."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from gpytorch.mlls import ExactMarginalLogLikelihood

from algorithms import gp, make_aligner
from algorithms.bayesian import GlobalBOParams, Surrogate
from algorithms.stage import Observation


def _data(n: int = 18, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(n, 2))
    y = np.exp(-((x[:, 0] - 0.4) ** 2 + (x[:, 1] - 0.6) ** 2) / 0.02) + 0.01 * rng.normal(size=n)
    return x, y


def _botorch_model(x: np.ndarray, y: np.ndarray) -> SingleTaskGP:
    return SingleTaskGP(torch.from_numpy(x), torch.from_numpy(y).unsqueeze(-1),
                        outcome_transform=Standardize(m=1))


def test_standardize_matches_botorch() -> None:
    x, y = _data()
    y_std, mean, std = gp.standardize(y)
    model = _botorch_model(x, y)
    np.testing.assert_allclose(y_std, model.train_targets.numpy(), rtol=0, atol=1e-14)
    assert gp.standardize(np.array([3.0]))[2] == 1.0  # one point: std 1, as BoTorch
    assert gp.standardize(np.array([2.0, 2.0]))[2] == 1.0  # constant: std 1


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0, 0.0), (0.03, 0.2, -0.1, 0.15)])
def test_objective_and_gradient_equal_gpytorchs(offset) -> None:
    x, y = _data()
    spec = gp.model_spec()
    raw = np.array(spec.initial_raw) + np.array(offset)
    model = _botorch_model(x, y)
    model.load_state_dict(gp.Hyper(raw).state_dict(), strict=False)
    model.train()
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    loss = -mll(model(*model.train_inputs), model.train_targets)
    loss.backward()
    value, grad = gp.Objective(x, gp.standardize(y)[0], spec)(raw)
    expected = gp.Hyper.from_state_dict(
        {name: p.grad for name, p in model.named_parameters()}, spec).raw
    assert value == pytest.approx(float(loss.detach()), rel=1e-12)
    np.testing.assert_allclose(grad, expected, rtol=1e-9, atol=1e-12)


def test_fit_equals_fit_gpytorch_mll() -> None:
    x, y = _data()
    spec = gp.model_spec()
    model = _botorch_model(x, y)
    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    expected = gp.Hyper.from_state_dict(dict(model.named_parameters()), spec).raw
    got = gp.fit(x, gp.standardize(y)[0], np.array(spec.initial_raw), None, spec)
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-9)


def test_grid_posterior_equals_botorchs_posterior() -> None:
    x, y = _data()
    spec = gp.model_spec()
    y_std, mean_y, std_y = gp.standardize(y)
    raw = gp.fit(x, y_std, np.array(spec.initial_raw), None, spec)
    model = _botorch_model(x, y)
    model.load_state_dict(gp.Hyper(raw).state_dict(), strict=False)
    model.eval()
    axes = (np.linspace(0, 1, 13), np.linspace(0, 1, 7))
    grid = torch.cartesian_prod(*(torch.from_numpy(a) for a in axes))
    with torch.no_grad():
        posterior = model.posterior(grid)
    mean, var = gp.Posterior(x, y_std, gp.Hyper(raw), mean_y, std_y).on_grid(*axes)
    np.testing.assert_allclose(mean, posterior.mean.squeeze(-1).numpy(), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(var, posterior.variance.squeeze(-1).numpy(), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", ["local_bo", "global_bo"])
@pytest.mark.parametrize("peak_v", [(60.0, 60.0), (97.1, 18.4)])
def test_closed_form_path_takes_the_decisions_of_the_botorch_path(
    name, peak_v, gaussian_stage_factory
) -> None:
    # Same objective to ~1e-15, same L-BFGS-B: identical traces on these problems. Warm
    # starts chain the capped fits, so on long runs a 1e-15 difference can eventually flip a
    # near-tie of the grid argmax; the benchmark suite's statistics are what must not change.
    traces = [
        make_aligner(name, {"gp_backend": backend}).run(
            gaussian_stage_factory(*peak_v, sigma_v=12.0), seed=1)
        for backend in ("closed_form", "botorch")
    ]
    assert traces[0].moves_v == traces[1].moves_v
    assert traces[0].powers_w == traces[1].powers_w


def test_a_failed_closed_form_fit_falls_back_to_botorch(monkeypatch) -> None:
    def failing(*args, **kwargs):
        raise gp.GPFitError("L-BFGS-B stopped: ABNORMAL")

    monkeypatch.setattr(gp, "fit", failing)
    surrogate = Surrogate(((0.0, 120.0), (0.0, 120.0)), GlobalBOParams())
    observations = [Observation(float(a), float(b), 1e-6 * (1 + a + b))
                    for a, b in [(10, 20), (60, 60), (100, 30), (30, 90)]]
    surrogate.suggest(observations)
    reference = Surrogate(((0.0, 120.0), (0.0, 120.0)), GlobalBOParams(gp_backend="botorch"))
    reference.suggest(observations)
    np.testing.assert_allclose(surrogate._raw, reference._raw, rtol=0, atol=0)
