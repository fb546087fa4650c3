"""Training loss of SPEC section 1 (trainer only; the engine never needs it).

``exp(-s_p) L_p + s_p + exp(-s_g) L_g + s_g + L_valid`` with learnable s_p,
s_g. L_p is the negative log-likelihood of the true (x, y) under the
predicted bivariate Gaussian (plus that of v under its normal for pose),
L_g the L2 distance of the unit quaternions, both averaged over the
(slot, step) entries whose future mask is 1. L_valid, the binary
cross-entropy of p_valid against the future mask, covers every entry and is
not re-weighted: the learned weights balance translation against rotation,
as in the paper. The xy profile has no rotation, so it has no s_g (a weight
on an always-zero term would run to minus infinity).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Keeps 1 - rho^2 and sigma away from 0 where tanh / exp saturate in float32.
_EPS = 1e-6


def bivariate_nll(target: Tensor, mean: Tensor, sigma: Tensor, rho: Tensor) -> Tensor:
    """-log N2(target | mean, sigma, rho) per entry; target, mean, sigma [..., 2], rho [...]."""
    log_sigma = torch.log(sigma.clamp_min(_EPS))
    z = (target - mean) / sigma.clamp_min(_EPS)
    one_minus_rho2 = (1.0 - rho * rho).clamp_min(_EPS)
    quad = z[..., 0] ** 2 + z[..., 1] ** 2 - 2.0 * rho * z[..., 0] * z[..., 1]
    return (
        math.log(2.0 * math.pi)
        + log_sigma.sum(dim=-1)
        + 0.5 * torch.log(one_minus_rho2)
        + quad / (2.0 * one_minus_rho2)
    )


def normal_nll(target: Tensor, mean: Tensor, sigma: Tensor) -> Tensor:
    """-log N(target | mean, sigma) per entry."""
    z = (target - mean) / sigma.clamp_min(_EPS)
    return 0.5 * math.log(2.0 * math.pi) + torch.log(sigma.clamp_min(_EPS)) + 0.5 * z * z


def masked_mean(values: Tensor, valid: Tensor) -> Tensor:
    """Mean over valid entries; 0 when there are none."""
    total = torch.where(valid, values, 0.0).sum()
    return total / valid.sum().clamp_min(1).to(values.dtype)


class MotionLoss(nn.Module):
    """The IA-TCNN loss with its learnable weights s_p (and s_g for pose)."""

    def __init__(self, profile: str):
        super().__init__()
        self.profile = profile
        self.s_p = nn.Parameter(torch.zeros(()))
        if profile == "pose":
            self.s_g = nn.Parameter(torch.zeros(()))

    def forward(
        self, prediction: dict[str, Tensor], future: Tensor, future_mask: Tensor
    ) -> dict[str, Tensor]:
        """Loss of a model output against ``future [B,N,T_pred,F]``, ``future_mask [B,N,T_pred]``.

        Prediction and future must be in the same frame. Future values at
        masked entries are never read (they may be garbage, even NaN).
        Returns ``loss`` and its parts ``position``, ``validity`` (and
        ``orientation`` for pose).
        """
        valid = future_mask > 0.5
        future = torch.where(valid[..., None], future, 0.0)
        mean, sigma = prediction["mean"], prediction["sigma"]
        position = bivariate_nll(future[..., :2], mean[..., :2], sigma[..., :2], prediction["rho"])
        if self.profile == "pose":
            position = position + normal_nll(future[..., 2], mean[..., 2], sigma[..., 2])
        l_p = masked_mean(position, valid)
        validity = F.binary_cross_entropy(prediction["p_valid"], valid.to(mean.dtype))
        parts = {"position": l_p, "validity": validity}
        loss = torch.exp(-self.s_p) * l_p + self.s_p + validity
        if self.profile == "pose":
            l_g = masked_mean(torch.linalg.vector_norm(future[..., 3:5] - prediction["quat"], dim=-1), valid)
            parts["orientation"] = l_g
            loss = loss + torch.exp(-self.s_g) * l_g + self.s_g
        return {"loss": loss, **parts}
