"""The training loss: correct likelihoods, masks that really mask, and it trains."""

import numpy as np
import pytest
import torch

from streetcross_ref import IATCNN, IATCNNConfig, MotionLoss
from streetcross_ref.loss import bivariate_nll, normal_nll
from streetcross_ref.scenes import random_scene


def toy_batch(profile: str, seed: int = 0):
    """A small model, a scene and a future that continues each walk in a straight line."""
    config = IATCNNConfig(profile=profile, n_max=3, t_obs=6, t_pred=4, kernel=3, filters=8)
    torch.manual_seed(seed)
    model = IATCNN(config)
    window, mask = random_scene(np.random.default_rng(seed), 4, config.n_max, config.t_obs, profile)
    window, mask = torch.from_numpy(window), torch.from_numpy(mask)
    last = window[:, :, -1:, :]
    steps = torch.arange(1, config.t_pred + 1, dtype=torch.float32)[None, None, :, None]
    future = last.repeat(1, 1, config.t_pred, 1)
    future[..., :2] = last[..., :2] + 0.5 * steps
    future_mask = mask[:, :, -1:].repeat(1, 1, config.t_pred)
    return model, window, mask, future, future_mask


def test_bivariate_nll_matches_torch_distributions():
    torch.manual_seed(1)
    mean, target = torch.randn(50, 2, dtype=torch.float64), torch.randn(50, 2, dtype=torch.float64)
    sigma = torch.rand(50, 2, dtype=torch.float64) + 0.2
    rho = torch.rand(50, dtype=torch.float64) * 1.8 - 0.9
    cov = torch.stack(
        [
            torch.stack([sigma[:, 0] ** 2, rho * sigma[:, 0] * sigma[:, 1]], dim=-1),
            torch.stack([rho * sigma[:, 0] * sigma[:, 1], sigma[:, 1] ** 2], dim=-1),
        ],
        dim=-2,
    )
    want = -torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(target)
    torch.testing.assert_close(bivariate_nll(target, mean, sigma, rho), want)
    want_1d = -torch.distributions.Normal(mean[:, 0], sigma[:, 0]).log_prob(target[:, 0])
    torch.testing.assert_close(normal_nll(target[:, 0], mean[:, 0], sigma[:, 0]), want_1d)


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_loss_is_finite_with_the_expected_parts(profile):
    model, window, mask, future, future_mask = toy_batch(profile)
    criterion = MotionLoss(profile)
    out = criterion(model(window, mask), future, future_mask)
    expected = {"loss", "position", "validity"} | ({"orientation"} if profile == "pose" else set())
    assert set(out) == expected
    assert all(torch.isfinite(v) for v in out.values())
    weights = {name for name, _ in criterion.named_parameters()}
    assert weights == ({"s_p", "s_g"} if profile == "pose" else {"s_p"})


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_masked_future_entries_carry_zero_weight(profile):
    model, window, mask, future, future_mask = toy_batch(profile)
    criterion = MotionLoss(profile)
    poisoned = future.clone()
    poisoned[future_mask == 0] = float("nan")

    def loss_and_grads(target):
        model.zero_grad()
        loss = criterion(model(window, mask), target, future_mask)["loss"]
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in model.parameters()]

    clean_loss, clean_grads = loss_and_grads(future)
    poisoned_loss, poisoned_grads = loss_and_grads(poisoned)
    assert torch.equal(clean_loss, poisoned_loss)
    assert all(torch.equal(a, b) for a, b in zip(clean_grads, poisoned_grads))


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_an_empty_future_leaves_only_the_validity_term(profile):
    model, window, mask, future, _ = toy_batch(profile)
    out = MotionLoss(profile)(model(window, mask), future, torch.zeros(future.shape[:-1]))
    assert out["position"] == 0.0
    if profile == "pose":
        assert out["orientation"] == 0.0
    # s_p = s_g = 0: the weighted terms vanish and the loss is the BCE alone.
    torch.testing.assert_close(out["loss"], out["validity"])


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_a_few_adam_steps_reduce_the_loss(profile):
    model, window, mask, future, future_mask = toy_batch(profile)
    criterion = MotionLoss(profile)
    optimiser = torch.optim.Adam([*model.parameters(), *criterion.parameters()], lr=5e-3)
    losses = []
    for _ in range(25):
        optimiser.zero_grad()
        loss = criterion(model(window, mask), future, future_mask)["loss"]
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]
