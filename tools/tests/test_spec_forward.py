"""A second, loop-level forward written from SPEC section 1 in numpy, checked against the goldens.

It shares only config parsing and file reading with the torch reference, and follows the formulas the Rust
engine implements (time-major, out[t] = b + sum_j W[:,:,j] x[t-(k-1-j)d]), so a
disagreement points at the reference rather than at the engine.
"""

from pathlib import Path

import numpy as np
import pytest

from export_weights import GOLDEN_CASES
from streetcross_ref import IATCNNConfig, read_safetensors

GOLDEN = Path(__file__).resolve().parent.parent.parent / "tests" / "golden"
CASES = [case.name for case in GOLDEN_CASES]


def causal_conv(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, d: int) -> np.ndarray:
    """x [L, Cin] time-major, weight [Cout, Cin, k] -> [L, Cout]."""
    length, k = x.shape[0], weight.shape[2]
    out = np.tile(bias, (length, 1))
    for t in range(length):
        for j in range(k):
            src = t - (k - 1 - j) * d
            if src >= 0:
                out[t] += weight[:, :, j] @ x[src]
    return out


def spec_dilations(cfg: IATCNNConfig) -> list[list[int]]:
    """A counter from 1, one step per conv; linconv all 1; conv_a and conv_b share one step."""
    if cfg.variant == "ia_linconv":
        return [[1], [1], [1]]
    schedule, counter = [], 1
    for b in range(3):
        if b == 1 and cfg.variant == "ia_drestcnn":
            schedule.append([counter, counter])
            counter += 1
        else:
            schedule.append(list(range(counter, counter + cfg.convs_per_block)))
            counter += cfg.convs_per_block
    return schedule


def spec_forward(cfg: IATCNNConfig, w: dict, window: np.ndarray, mask: np.ndarray) -> dict:
    """One batch element: window [N, T_obs, F], mask [N, T_obs]."""
    n, t_obs, f = window.shape
    s = cfg.input_scale
    last = [max((t for t in range(t_obs) if mask[i, t] == 1), default=None) for i in range(n)]
    seen = [i for i in range(n) if last[i] is not None]
    origin = np.zeros(2)
    if cfg.origin == "centroid" and seen:
        origin = np.mean([window[i, last[i], :2] for i in seen], axis=0)

    per_slot = f + int(cfg.mask_channel)
    x = np.zeros((t_obs + cfg.t_pred, n * per_slot))
    last_norm = np.zeros((n, f))
    valid_frames = [[] for _ in range(n)]  # (t, normalised x, y) of every valid frame
    for i in range(n):
        for t in range(t_obs):
            if mask[i, t] != 1:
                continue
            feat = window[i, t].astype(np.float64).copy()
            feat[:2] = (feat[:2] - origin) * s
            if f == 5:
                feat[2] *= s
            x[t, i * per_slot : i * per_slot + f] = feat
            if cfg.mask_channel:
                x[t, i * per_slot + f] = 1.0
            valid_frames[i].append((t, feat[:2].copy()))
            if t == last[i]:
                last_norm[i] = feat[:f]

    blocks = run_blocks(cfg, w, x)
    head = blocks[-1][-cfg.t_pred :] @ w["head.weight"].T + w["head.bias"]
    raw = head.reshape(cfg.t_pred, n, cfg.head_params).transpose(1, 0, 2)
    pose = cfg.profile == "pose"
    mu = raw[..., :3] if pose else raw[..., :2]
    log_sigma = raw[..., 3:6] if pose else raw[..., 2:4]
    mean = mu.copy()
    quat_base = np.zeros((n, 2))
    if cfg.residual and cfg.residual_base == "last_position":
        mean[..., :2] += last_norm[:, None, :2]
    elif cfg.residual:  # constant_velocity, from the last two valid frames
        for i in range(n):
            if not valid_frames[i]:
                continue
            t_last, p_last = valid_frames[i][-1]
            v = np.zeros(2)
            if len(valid_frames[i]) >= 2:
                t_prev, p_prev = valid_frames[i][-2]
                v = (p_last - p_prev) / (t_last - t_prev)
            for k in range(cfg.t_pred):
                mean[i, k, :2] += p_last + (t_obs + k - t_last) * v
            if pose:
                mean[i, :, 2] += last_norm[i, 2]
                quat_base[i] = last_norm[i, 3:5]
    mean /= s
    mean[..., :2] += origin
    sigma = np.exp(log_sigma) / s
    rho = np.tanh(raw[..., 6 if pose else 4])
    for i in range(n):
        for k in range(cfg.t_pred):
            cov = floored(position_cov(sigma[i, k], rho[i, k]), cfg, k)
            sigma[i, k, :2], rho[i, k] = gaussian_of(cov)
    out = {
        "mean": mean,
        "sigma": sigma,
        "rho": rho,
        "p_valid": 1 / (1 + np.exp(-raw[..., -1])),
        "trace.input": x,
        "trace.origin": origin,
        "trace.block0": blocks[0],
        "trace.block1": blocks[1],
        "trace.block2": blocks[2],
        "trace.head": head,
    }
    if pose:
        q = raw[..., 7:9] + quat_base[:, None, :]
        out["quat"] = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    return out


def position_cov(sigma: np.ndarray, rho: float) -> np.ndarray:
    """The 2x2 covariance of (sigma_x, sigma_y, ...) and rho."""
    c = rho * sigma[0] * sigma[1]
    return np.array([[sigma[0] ** 2, c], [c, sigma[1] ** 2]])


def floored(cov: np.ndarray, cfg: IATCNNConfig, k: int) -> np.ndarray:
    """Extension sigma_floor: step k's covariance plus (sigma_floor * (k + 1))^2 I."""
    return cov + (cfg.sigma_floor * (k + 1)) ** 2 * np.eye(2)


def gaussian_of(cov: np.ndarray) -> tuple[np.ndarray, float]:
    """(sigma_x, sigma_y) and rho of a 2x2 covariance."""
    sx, sy = np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])
    return np.array([sx, sy]), cov[0, 1] / (sx * sy)


def run_blocks(cfg: IATCNNConfig, w: dict, x: np.ndarray) -> list[np.ndarray]:
    """The three blocks of SPEC section 1 on one time-major sequence."""
    def conv(name, h, d):
        return causal_conv(h, w[f"{name}.weight"], w[f"{name}.bias"], d)

    act = (lambda v: np.maximum(v, 0)) if cfg.variant == "ia_drestcnn" else np.tanh
    dil = spec_dilations(cfg)
    blocks, h = [], x
    for b in range(3):
        if b == 1 and cfg.variant == "ia_drestcnn":
            inner = np.maximum(conv("blocks.1.conv_a", h, dil[1][0]), 0)
            h = np.maximum(h + conv("blocks.1.conv_b", inner, dil[1][1]), 0)
        else:
            for j, d in enumerate(dil[b]):
                h = conv(f"blocks.{b}.convs.{j}", h, d)
            h = act(h)
        blocks.append(h)
    return blocks


def spec_forward_agent(cfg: IATCNNConfig, w: dict, window: np.ndarray, mask: np.ndarray) -> dict:
    """SPEC "Agent frame" for one batch element, ego by ego: outputs [N, ...], traces [N, ...]."""
    n, t_obs, f = window.shape
    s, k_nb, pose = cfg.input_scale, cfg.neighbours, cfg.profile == "pose"
    frames = [[t for t in range(t_obs) if mask[i, t] == 1] for i in range(n)]
    seen = [i for i in range(n) if frames[i]]
    last = {i: window[i, frames[i][-1]].astype(np.float64) for i in seen}
    origin = np.zeros(2)
    if cfg.origin == "centroid" and seen:
        origin = np.mean([last[i][:2] for i in seen], axis=0)
    per_slot = f + int(cfg.mask_channel)
    length = t_obs + cfg.t_pred
    p = cfg.head_params
    out = {
        "mean": np.zeros((n, cfg.t_pred, 3 if pose else 2)),
        "sigma": np.ones((n, cfg.t_pred, 3 if pose else 2)),
        "rho": np.zeros((n, cfg.t_pred)),
        "p_valid": np.zeros((n, cfg.t_pred)),
        "trace.input": np.zeros((n, length, (k_nb + 1) * per_slot)),
        "trace.origin": origin,
        "trace.ego": np.zeros((n, 3)),
        "trace.neighbours": -np.ones((n, k_nb)),
        "trace.head": np.zeros((n, cfg.t_pred, p)),
        **{f"trace.block{b}": np.zeros((n, length, cfg.filters)) for b in range(3)},
    }
    if pose:
        out["quat"] = np.tile([1.0, 0.0], (n, cfg.t_pred, 1))
    if cfg.sigma_floor > 0:  # ARCP's G reads these
        out["trace.unfloored_sigma"] = out["sigma"].copy()
        out["trace.unfloored_rho"] = out["rho"].copy()
    for i in seen:
        p_i = last[i][:2]
        if pose:
            theta = 2 * np.arctan2(last[i][4], last[i][3])
        else:
            theta = 0.0
            if len(frames[i]) >= 2:
                step = p_i - window[i, frames[i][-2], :2].astype(np.float64)
                if np.hypot(*step) >= cfg.heading_min_step:
                    theta = np.arctan2(step[1], step[0])
        c, sn = np.cos(theta), np.sin(theta)
        others = sorted((float(np.sum((last[j][:2] - p_i) ** 2)), j) for j in seen if j != i)[:k_nb]
        members = [i] + [j for _, j in others]
        x = np.zeros((length, (k_nb + 1) * per_slot))
        ego_frames = []  # (t, ego-frame features) of the ego's valid frames
        for m, j in enumerate(members):
            for t in frames[j]:
                raw = window[j, t].astype(np.float64)
                d = raw[:2] - p_i
                feat = [(c * d[0] + sn * d[1]) * s, (-sn * d[0] + c * d[1]) * s]
                if pose:
                    ch, sh = np.cos(theta / 2), np.sin(theta / 2)
                    feat += [raw[2] * s, raw[3] * ch + raw[4] * sh, raw[4] * ch - raw[3] * sh]
                x[t, m * per_slot : m * per_slot + f] = feat
                if cfg.mask_channel:
                    x[t, m * per_slot + f] = 1.0
                if m == 0:
                    ego_frames.append((t, np.array(feat)))
        blocks = run_blocks(cfg, w, x)
        head = blocks[-1][-cfg.t_pred :] @ w["head.weight"].T + w["head.bias"]  # [T_pred, P]
        mu = head[:, :3].copy() if pose else head[:, :2].copy()
        quat_base = np.zeros(2)
        t_last, last_feat = ego_frames[-1]
        if cfg.residual and cfg.residual_base == "last_position":
            mu[:, :2] += last_feat[:2]
        elif cfg.residual:
            v = np.zeros(2)
            if len(ego_frames) >= 2:
                t_prev, prev_feat = ego_frames[-2]
                v = (last_feat[:2] - prev_feat[:2]) / (t_last - t_prev)
            for k in range(cfg.t_pred):
                mu[k, :2] += last_feat[:2] + (t_obs + k - t_last) * v
            if pose:
                mu[:, 2] += last_feat[2]
                quat_base = last_feat[3:5]
        sig = np.exp(head[:, 3:6] if pose else head[:, 2:4])
        r = np.tanh(head[:, 6 if pose else 4])
        rot = np.array([[c, -sn], [sn, c]])
        for k in range(cfg.t_pred):
            out["mean"][i, k, :2] = rot @ mu[k, :2] / s + p_i
            cov = np.array([[sig[k, 0] ** 2, r[k] * sig[k, 0] * sig[k, 1]],
                            [r[k] * sig[k, 0] * sig[k, 1], sig[k, 1] ** 2]])
            cov = rot @ cov @ rot.T / s**2
            if cfg.sigma_floor > 0:
                out["trace.unfloored_sigma"][i, k, :2], out["trace.unfloored_rho"][i, k] = gaussian_of(cov)
            out["sigma"][i, k, :2], out["rho"][i, k] = gaussian_of(floored(cov, cfg, k))
        if pose:
            out["mean"][i, :, 2] = mu[:, 2] / s
            out["sigma"][i, :, 2] = sig[:, 2] / s
            q = head[:, 7:9] + quat_base
            q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
            ch, sh = np.cos(theta / 2), np.sin(theta / 2)
            out["quat"][i] = np.stack([q[:, 0] * ch - q[:, 1] * sh, q[:, 1] * ch + q[:, 0] * sh], -1)
        out["p_valid"][i] = 1 / (1 + np.exp(-head[:, -1]))
        out["trace.input"][i] = x
        out["trace.ego"][i] = [p_i[0], p_i[1], theta]
        out["trace.neighbours"][i, : len(members) - 1] = members[1:]
        out["trace.head"][i] = head
        for b in range(3):
            out[f"trace.block{b}"][i] = blocks[b]
    return out


@pytest.mark.parametrize("case", CASES)
def test_spec_forward_reproduces_golden(case):
    weights, metadata = read_safetensors(GOLDEN / f"{case}.safetensors")
    cfg = IATCNNConfig.from_json(metadata["config"])
    w = {name: t.double().numpy() for name, t in weights.items()}
    io = {name: t.numpy() for name, t in read_safetensors(GOLDEN / f"{case}.io.safetensors")[0].items()}
    n = cfg.n_max
    for b in range(io["window"].shape[0]):
        if cfg.frame == "agent":
            got = spec_forward_agent(cfg, w, io["window"][b], io["mask"][b])
            seen = (io["mask"][b] == 1).any(-1)
            for name, value in got.items():
                if name not in io:  # a case written without its block traces
                    assert name.startswith("trace.block"), name
                    continue
                per_window = ("mean", "sigma", "rho", "p_valid", "quat", "trace.origin",
                              "trace.unfloored_sigma", "trace.unfloored_rho")
                want = io[name][b] if name in per_window \
                    else io[name][b * n : (b + 1) * n]
                if name.startswith("trace.block") or name == "trace.head":
                    want, value = want[seen], value[seen]  # unspecified for slots with no valid frame
                np.testing.assert_allclose(want, value, rtol=1e-5, atol=1e-6, err_msg=f"{case} {name} [{b}]")
            continue
        got = spec_forward(cfg, w, io["window"][b], io["mask"][b])
        assert set(got) == set(io) - {"window", "mask"}
        for name, value in got.items():
            np.testing.assert_allclose(io[name][b], value, rtol=1e-5, atol=1e-6, err_msg=f"{case} {name} [{b}]")
