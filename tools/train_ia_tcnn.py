#!/usr/bin/env python3
"""Training of IA-TCNN (and variants) on ETH/UCY (leave one scene out), L-CAS and DUT.

```
train_ia_tcnn.py --scene eth|hotel|univ|zara1|zara2|all | --dataset lcas|dut | --dataset scenarios --data D
                 [--frame agent|scene] [--neighbours 7] [--filters 128] [--kernel 30]
                 [--variant ia_tcnn|ia_linconv|ia_drestcnn] [--epochs N] [--minutes M]
                 [--lr-schedule constant|cosine] [--ade-weight W] [--loss-weights fixed|learned]
                 [--turn-jitter DEG] [--scale-jitter J] [--noise M]
                 [--seed S] [--n-max 80] [--origin centroid|robot] [--batch 64]
                 [--augment rot|none] [--residual-base constant_velocity|last_position]
                 [--data DIR] [--out W.safetensors]
```

``--scene all`` trains the five held-out scenes one after another (``--out``
then names a folder: ``<out>/<scene>/<variant>.safetensors``).

Trains on ``<data>/eth_ucy/<scene>/train/*.txt``, selects the model on
``<scene>/val/*.txt`` (the test split is never read) and writes the best
model (f16, ``streetcross_ref.files`` format) to ``--out`` every time val
improves, so an interrupted run still leaves a usable file. Every data set's
windows are the engine's own (``streetcross export-windows``, run through
``cargo run --release`` on first use and cached under ``--windows-dir``):
ETH/UCY (``--dataset eth_ucy --scene S --min-scored 0``), L-CAS, DUT, and
``--dataset scenarios --data D``, a simulated crossing data set, windows of
what the robot's tracker saw (xy, T_obs 8, T_pred 12, 2.5 fps, N_max 80).

``--frame agent`` (the default; SPEC "Agent frame"): every slot with a valid
frame and a future is one sample, seen in its own frame with its K nearest
neighbours (``streetcross_ref.ia_tcnn.ego_views``, built once); minibatches
of egos; mirror, small heading turns, scale and observation-noise
augmentation; loss NLL + validity BCE (+ ``--ade-weight`` times the mean
distance); selection on val ADE + FDE / 2. ``--frame scene`` is the
paper's scene tensor (selection on val ADE).

ETH/UCY windowing is the Social-GAN protocol of the Rust evaluator
(``src/eval/eth_ucy.rs``): per file, sorted distinct frame ids; every run of
20 consecutive distinct frames (stride 1) is a window (T_obs 8, T_pred 12);
slots are the agents seen in the 8 observed frames ordered by first
detection in the window, ties by smaller id, at most N_max (the rest are
dropped and counted). Training keeps every window with at least one observed
agent (``--min-scored 0``); val is scored as the evaluator scores, on the
windows with at least 2 agents present in all 20 frames. Targets are each
slot's 12 future positions with a future mask (agent has a row at that step).
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import subprocess
import sys
import time
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))

from streetcross_ref import IATCNN, IATCNNConfig, MotionLoss  # noqa: E402
from streetcross_ref.files import load_weights, stored_weights, write_weights  # noqa: E402
from streetcross_ref.ia_tcnn import CausalConv1d, decode_ego, ego_views, residual_base, to_ego_frame  # noqa: E402
from streetcross_ref.loss import masked_mean  # noqa: E402

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
REPO = Path(__file__).resolve().parent.parent


# --------------------------------------------------------------------------
# data


@dataclass
class Windows:
    """Stacked windows: inputs, targets, and which agents are scored."""

    window: np.ndarray  # [W, N, T_obs, 2] raw world metres, 0 where masked
    mask: np.ndarray  # [W, N, T_obs] 0/1
    future: np.ndarray  # [W, N, T_pred, 2]
    future_mask: np.ndarray  # [W, N, T_pred]
    seen: np.ndarray  # [W] agents in slots (the export counts the ones beyond N_max: meta["dropped_agents"])

    def __len__(self) -> int:
        return len(self.window)

    @property
    def scored(self) -> np.ndarray:
        """[W, N]: present in all 20 frames."""
        return (self.mask > 0.5).all(-1) & (self.future_mask > 0.5).all(-1)

    def subset(self, keep: np.ndarray) -> Windows:
        return Windows(self.window[keep], self.mask[keep], self.future[keep], self.future_mask[keep], self.seen[keep])


# Every data set's windows come from the engine itself (`streetcross export-windows`),
# so training and evaluation cannot disagree on the protocol.
DATASET_N_MAX = {"eth_ucy": 80, "lcas": 32, "dut": 96, "scenarios": 80}

# ETH/UCY: the evaluator scores windows with at least this many agents present in all
# 20 frames (src/eval/eth_ucy.rs MIN_SCORED); training reads every window (--min-scored 0).
ETH_UCY_MIN_SCORED = 2


def exported_windows(dataset: str, split: str, n_max: int, folder: Path, data: Path | None,
                     scene: str | None = None) -> tuple[Windows, dict]:
    """The engine's windows of one split, exported on first use.

    ``eth_ucy``: the windows of ``<data>/<scene>/<split>/`` with ``--min-scored 0``
    (``data`` the folder holding the scenes); the others: the data set's own split.
    """
    from streetcross_ref.files import read_safetensors

    stem = f"{dataset}_{split}_n{n_max}"
    extra: list[str] = []
    if dataset == "eth_ucy":
        if scene is None:
            raise ValueError("eth_ucy windows need a scene")
        stem = f"{dataset}_{scene}_{split}_n{n_max}_min0"
        extra = ["--scene", scene, "--min-scored", "0"]
    if dataset == "scenarios":
        # One cache per simulated data set: its folder, resolved, names it.
        data = data.resolve()
        stem = f"{dataset}_{hashlib.sha1(str(data).encode()).hexdigest()[:10]}_{split}_n{n_max}"
    path = folder / f"{stem}.safetensors"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        cmd = ["cargo", "run", "--release", "--quiet", "--", "export-windows", "--dataset", dataset, *extra,
               "--split", split, "--n-max", str(n_max), "--out", str(path)]
        if data is not None:
            cmd += ["--data", str(data)]
        subprocess.run(cmd, cwd=REPO, check=True)
    tensors, meta = read_safetensors(path)
    get = lambda name: tensors[name].numpy().astype(np.float32)  # noqa: E731
    mask = get("mask")
    seen = (mask > 0.5).any(-1).sum(-1).astype(np.int64)  # agents beyond N_max: meta["dropped_agents"]
    windows = Windows(get("window"), mask, get("future"), get("future_mask"), seen)
    return windows, meta


def default_data_root() -> Path:
    env = os.environ.get("STREETCROSS_DATA")
    if env:
        return Path(env)
    beside = REPO.parent / "shared" / "data"
    return beside if beside.exists() else Path("/work/shared/data")


# --------------------------------------------------------------------------
# model


def _fast_causal_forward(self: CausalConv1d, x: torch.Tensor) -> torch.Tensor:
    """The same causal conv, skipping the taps that only ever see the zero padding.

    Tap j of a kernel k, dilation d looks (k-1-j)*d steps back; with L steps
    only lags <= L-1 can reach real input, so the others contribute exactly 0
    (and get exactly zero gradient). Identical result, 2-3x less work at L=20.
    """
    k, d = self.kernel_size[0], self.dilation[0]
    taps = min(k, (x.shape[-1] - 1) // d + 1)
    weight = self.weight[:, :, k - taps :]
    return F.conv1d(F.pad(x, ((taps - 1) * d, 0)), weight, self.bias, dilation=d)


def speed_up(model: IATCNN) -> IATCNN:
    """Per-instance patch of every causal conv (the class itself is untouched)."""
    for module in model.modules():
        if isinstance(module, CausalConv1d):
            module.forward = types.MethodType(_fast_causal_forward, module)
    return model


def init_scaled(model: IATCNN, seed: int) -> IATCNN:
    """Variance-preserving init for the taps that see data; the head starts at zero.

    torch's default conv init divides by the full fan-in (C_in * k), but at L = 20
    most of a dilated kernel 30 only ever sees the zero padding, so every block
    shrinks the signal (the last block's output is ~0.05) and training crawls.
    Here each conv gets U(-b, b), b = sqrt(3 / (C_in * taps that reach data)),
    zero bias; the head is zero, so the untrained model predicts "stay put"
    with sigma 1 / input_scale.
    """
    g = torch.Generator().manual_seed(seed)
    length = model.config.length
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, CausalConv1d):
                k, d = module.kernel_size[0], module.dilation[0]
                taps = min(k, (length - 1) // d + 1)
                bound = math.sqrt(3.0 / (module.in_channels * taps))
                module.weight.copy_((torch.rand(module.weight.shape, generator=g) * 2 - 1) * bound)
                module.bias.zero_()
        model.head.weight.zero_()
        model.head.bias.zero_()
    return model


def silence_unseen_slots(model: IATCNN, slots_seen: int) -> IATCNN:
    """Zero the first conv's input weights of slots no training window fills.

    Such a slot's input is always zero in training, so its weights would keep
    their random init and, when a test scene does fill it, add noise to every
    agent's features. Zero they stay zero (zero input, zero gradient) and the
    slot's head rows keep predicting the residual base alone.
    """
    per_slot = model.config.features + int(model.config.mask_channel)
    with torch.no_grad():
        first = model.blocks[0]
        conv = first.convs[0] if hasattr(first, "convs") else first.conv_a
        conv.weight[:, slots_seen * per_slot :, :] = 0.0
    return model


def to_tensors(data: Windows, index: np.ndarray | slice) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(np.ascontiguousarray(getattr(data, f)[index]))
                 for f in ("window", "mask", "future", "future_mask"))


def rotate(window: torch.Tensor, future: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Whole-scene random rotation and x-flip per batch element (masked entries stay 0)."""
    b = window.shape[0]
    theta = torch.rand(b, generator=generator) * 2 * math.pi
    flip = torch.where(torch.rand(b, generator=generator) < 0.5, -1.0, 1.0)
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.stack([torch.stack([c * flip, -s], -1), torch.stack([s * flip, c], -1)], -2)  # [B,2,2]
    return rotate_features(window, rot, theta, flip), rotate_features(future, rot, theta, flip)


def rotate_features(x: torch.Tensor, rot: torch.Tensor, theta: torch.Tensor, flip: torch.Tensor) -> torch.Tensor:
    """(x, y[, v, qw, qz]) of [B, N, T, F] under x -> flip * x, then a rotation by theta."""
    xy = torch.einsum("bij,bntj->bnti", rot, x[..., :2])
    if x.shape[-1] == 2:
        return xy
    yaw = 2.0 * torch.atan2(x[..., 4], x[..., 3])
    mirrored = torch.where(flip[:, None, None] < 0, math.pi - yaw, yaw)
    yaw = mirrored + theta[:, None, None]
    keep = (x[..., 3:5].abs().sum(-1) > 0).to(x.dtype)  # masked entries stay all-zero
    quat = torch.stack([torch.cos(yaw / 2), torch.sin(yaw / 2)], -1) * keep[..., None]
    return torch.cat([xy, x[..., 2:3], quat], dim=-1)


@torch.no_grad()
def evaluate(model: IATCNN, data: Windows, batch: int = 256, min_scored: int = 2) -> dict[str, float]:
    """ADE / FDE (m) of the predicted means over agents present in all 20 frames.

    Windows count only with at least ``min_scored`` such agents (the Social-GAN
    rule the evaluator's reference counts use).
    """
    scored_all = data.scored
    keep = np.flatnonzero(scored_all.sum(1) >= min_scored)
    ade_sum = fde_sum = 0.0
    agents = 0
    for i in range(0, len(keep), batch):
        idx = keep[i : i + batch]
        window, mask, future, _ = to_tensors(data, idx)
        mean = model(window, mask)["mean"][..., :2]
        dist = torch.linalg.vector_norm(mean - future[..., :2], dim=-1)  # [B, N, T]
        scored = torch.from_numpy(scored_all[idx])
        ade_sum += dist.mean(-1)[scored].sum().item()
        fde_sum += dist[..., -1][scored].sum().item()
        agents += int(scored.sum())
    n = max(agents, 1)
    return {"ade": ade_sum / n, "fde": fde_sum / n, "agents": agents, "windows": len(keep)}


def train_step(model, loss_fn, optimizer, window, mask, future, future_mask, clip: float) -> float:
    model.train()
    out = model(window, mask)
    loss = loss_fn(out, future, future_mask)["loss"]
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(list(model.parameters()) + list(loss_fn.parameters()), clip)
    optimizer.step()
    return loss.item()


def export(model: IATCNN, path: Path, trained_on: str, dtype: str = "f16") -> None:
    """Write the weight file (atomically: a reader never sees half a file)."""
    config = _with_trained_on(model.config, trained_on)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    write_weights(tmp, config, stored_weights(model, dtype))
    os.replace(tmp, path)


def _with_trained_on(config: IATCNNConfig, trained_on: str) -> IATCNNConfig:
    fields = {k: v for k, v in config.to_dict().items() if k not in ("format_version", "network")}
    return IATCNNConfig(**{**fields, "trained_on": trained_on})


# --------------------------------------------------------------------------
# agent frame (SPEC "Agent frame"): one sample per ego, weights shared by all


@dataclass
class EgoSet:
    """Every ego of a set of windows, as the network sees it (built once, reused every epoch).

    ``input [E, L, C0]``, ``base [E, T_pred, F]`` (residual base), ``target [E, T_pred, F]`` and
    ``target_mask [E, T_pred]`` in the ego's scaled frame, ``scored [E]``: present in every
    frame of a window with at least ``min_scored`` such agents (the evaluator's rule).
    """

    input: torch.Tensor
    base: torch.Tensor
    target: torch.Tensor
    target_mask: torch.Tensor
    scored: torch.Tensor

    def __len__(self) -> int:
        return len(self.input)

    def take(self, index: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.input[index], self.base[index], self.target[index], self.target_mask[index]


def ego_set(data: Windows, config: IATCNNConfig, min_scored: int, chunk: int = 256) -> EgoSet:
    """The egos of ``data`` with at least one future frame (the rest have nothing to learn from)."""
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in ("input", "base", "target", "target_mask", "scored")}
    scored_windows = data.scored.sum(1) >= min_scored
    for i in range(0, len(data), chunk):
        idx = slice(i, i + chunk)
        window = torch.from_numpy(np.ascontiguousarray(data.window[idx]))
        mask = torch.from_numpy(np.ascontiguousarray(data.mask[idx]))
        future = torch.from_numpy(np.ascontiguousarray(data.future[idx]))
        future_mask = torch.from_numpy(np.ascontiguousarray(data.future_mask[idx])) > 0.5
        views = ego_views(window, mask > 0.5, config)
        e = views["input"].shape[0]
        pose = views["pose"]
        future = future.reshape(e, *future.shape[2:])
        target = to_ego_frame(future, pose[:, None, :2], pose[:, None, 2], config)
        target_mask = future_mask.reshape(e, -1)
        target = torch.where(target_mask[..., None], target, 0.0)
        scored = torch.from_numpy(data.scored[idx] & scored_windows[idx, None]).reshape(e)
        keep = views["seen"] & target_mask.any(-1)
        for name, value in (("input", views["input"]), ("base", views["base"]), ("target", target),
                            ("target_mask", target_mask), ("scored", scored)):
            parts[name].append(value[keep])
    return EgoSet(**{k: torch.cat(v) for k, v in parts.items()})


def ego_forward(model: IATCNN, x: torch.Tensor, base: torch.Tensor) -> dict[str, torch.Tensor]:
    """The network on ego inputs ``[E, L, C0]``: distributions in each ego's scaled frame."""
    cfg = model.config
    final = model.run_blocks(x.transpose(1, 2))[-1][:, :, -cfg.t_pred :].transpose(1, 2)
    return decode_ego(model.head(final), base, cfg)


def augment_egos(x, target, config: IATCNNConfig, generator: torch.Generator, args: argparse.Namespace):
    """Augmented ego inputs and targets, and the residual base recomputed from the new input.

    - a mirror (y -> -y) for half the egos;
    - a small turn of the ego frame (in the ego frame a whole-scene rotation changes
      nothing; what varies is the heading, one noisy displacement);
    - a common scale of positions and speed (people walk at different speeds);
    - observation noise: N(0, sigma^2) on every observed position, sigma ~ U(0, noise)
      per ego, after which the view is re-centred on the ego's noisy last position,
      as the engine centres a real noisy track. The targets stay clean, so the network
      learns to estimate motion from a noisy history instead of trusting its last step.
    Masked entries are zero and stay zero.
    """
    e, length = x.shape[:2]
    f = config.features
    per_slot = f + 1
    slots = x.shape[-1] // per_slot
    x = x.clone().view(e, length, slots, per_slot)
    target = target.clone()
    valid = x[..., f] > 0.5  # [E, L, slots]
    flip = torch.where(torch.rand(e, generator=generator) < 0.5, -1.0, 1.0)
    phi = torch.randn(e, generator=generator) * math.radians(args.turn_jitter)
    scale = 1.0 + (torch.rand(e, generator=generator) * 2 - 1) * args.scale_jitter
    c, s = torch.cos(phi), torch.sin(phi)

    def turn(v: torch.Tensor) -> None:
        shape = (e,) + (1,) * (v.dim() - 2)
        cx, sx, fx, kx = c.view(shape), s.view(shape), flip.view(shape), scale.view(shape)
        px, py = v[..., 0].clone(), v[..., 1] * fx
        v[..., 0], v[..., 1] = (cx * px - sx * py) * kx, (sx * px + cx * py) * kx
        if f == 5:
            v[..., 2] = v[..., 2] * kx
            qw, qz = v[..., 3].clone(), v[..., 4] * fx
            ch, sh = torch.cos(phi / 2).view(shape), torch.sin(phi / 2).view(shape)
            v[..., 3], v[..., 4] = qw * ch - qz * sh, qz * ch + qw * sh

    turn(x)
    turn(target)
    if args.noise > 0:
        sigma = torch.rand(e, generator=generator) * args.noise * config.input_scale
        noise = torch.randn(e, length, slots, 2, generator=generator) * sigma.view(e, 1, 1, 1)
        x[..., :2] += torch.where(valid[..., None], noise, 0.0)
        t_obs = config.t_obs
        steps = torch.arange(t_obs)
        t_last = torch.where(valid[:, :t_obs, 0], steps, -1).amax(-1).clamp_min(0)
        shift = x[torch.arange(e), t_last, 0, :2]  # the ego's noisy last position
        x[..., :2] -= torch.where(valid[..., None], shift.view(e, 1, 1, 2), 0.0)
        target[..., :2] -= shift.view(e, 1, 2)
    ego = x[:, : config.t_obs, :1, :f].transpose(1, 2)  # [E, 1, T_obs, F]
    base = residual_base(ego, valid[:, : config.t_obs, :1].transpose(1, 2), config.t_pred, config.residual_base)
    return x.view(e, length, -1), base[:, 0], target




@torch.no_grad()
def evaluate_egos(model: IATCNN, egos: EgoSet, batch: int = 4096) -> dict[str, float]:
    """ADE / FDE (m) of the means over the scored egos; distances are rotation-invariant,
    so the ego frame gives the caller's figures (divided by input_scale)."""
    model.eval()
    s = model.config.input_scale
    idx = torch.nonzero(egos.scored).squeeze(1)
    ade = fde = 0.0
    for i in range(0, len(idx), batch):
        x, base, target, _ = egos.take(idx[i : i + batch])
        mean = ego_forward(model, x, base)["mean"][..., :2]
        dist = torch.linalg.vector_norm(mean - target[..., :2], dim=-1) / s
        ade += dist.mean(-1).sum().item()
        fde += dist[:, -1].sum().item()
    n = max(len(idx), 1)
    return {"ade": ade / n, "fde": fde / n, "agents": len(idx)}


def cv_egos(egos: EgoSet, s: float) -> dict[str, float]:
    """The residual base alone (constant velocity for that base) on the scored egos."""
    base, target = egos.base[egos.scored][..., :2], egos.target[egos.scored][..., :2]
    dist = torch.linalg.vector_norm(base - target, dim=-1) / s
    return {"ade": dist.mean(-1).mean().item(), "fde": dist[:, -1].mean().item()}


def train_agent(args: argparse.Namespace, train: Windows, val: Windows, profile: str, t_obs: int, t_pred: int,
                min_scored: int, held_out: str, name: str) -> int:
    """Agent-frame training: ego samples built once, shuffled minibatches of egos."""
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed + 1)
    config = IATCNNConfig(profile=profile, n_max=args.n_max, t_obs=t_obs, t_pred=t_pred, variant=args.variant,
                          kernel=args.kernel, filters=args.filters, origin=args.origin, input_scale=args.input_scale,
                          residual=True, residual_base=args.residual_base, frame="agent",
                          neighbours=args.neighbours)
    t0 = time.monotonic()
    train_egos = ego_set(train, config, min_scored)
    val_egos = ego_set(val, config, min_scored)
    print(f"{name}: {len(train_egos)} train egos ({int(train_egos.scored.sum())} scored), "
          f"{len(val_egos)} val egos ({int(val_egos.scored.sum())} scored); built in {time.monotonic() - t0:.1f} s",
          flush=True)
    cv = cv_egos(val_egos, args.input_scale)
    print(f"val residual base alone ({args.residual_base}): ADE {cv['ade']:.4f} FDE {cv['fde']:.4f}", flush=True)

    model = speed_up(IATCNN(config))
    if args.init == "scaled":
        init_scaled(model, args.seed)
    loss_fn = MotionLoss(profile)
    params = list(model.parameters()) + list(loss_fn.parameters())
    optimizer = torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    # Epoch 0 (the untrained model: the residual base alone) is a candidate too, so a
    # training run that never beats its base on val ships the base, not something worse.
    best = evaluate_egos(model, val_egos)
    print(f"epoch 0: val ADE {best['ade']:.4f} FDE {best['fde']:.4f} ({best['agents']} agents)", flush=True)
    best_score, best_epoch, best_metrics = best["ade"] + best["fde"] / 2, 0, best
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    budget = args.minutes * 60.0
    start = time.monotonic()
    epoch, out_of_time = 0, False
    n = len(train_egos)
    while epoch < args.epochs and not out_of_time:
        epoch += 1
        if args.lr_schedule == "cosine":  # by epoch, so a run is the same however fast the machine is
            for group in optimizer.param_groups:
                group["lr"] = args.lr * 0.5 * (1 + math.cos(math.pi * (epoch - 1) / args.epochs))
        model.train()
        order = torch.from_numpy(rng.permutation(n))
        losses = []
        for i in range(0, n, args.batch):
            x, base, target, target_mask = train_egos.take(order[i : i + args.batch])
            if args.augment != "none":
                x, base, target = augment_egos(x, target, config, gen, args)
            pred = ego_forward(model, x, base)
            parts = loss_fn(pred, target, target_mask)
            if args.loss_weights == "learned":
                loss = parts["loss"]
            else:
                loss = parts["position"] + parts["validity"] + parts.get("orientation", 0.0)
            if args.ade_weight > 0:
                dist = torch.linalg.vector_norm(pred["mean"][..., :2] - target[..., :2], dim=-1)
                loss = loss + args.ade_weight * masked_mean(dist, target_mask)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, args.clip)
            optimizer.step()
            losses.append(loss.item())
            if time.monotonic() - start > budget:
                out_of_time = True
                break
        metrics = evaluate_egos(model, val_egos)
        score = metrics["ade"] + metrics["fde"] / 2  # ADE and FDE both matter; FDE is about twice ADE
        improved = score < best_score
        print(f"epoch {epoch}: train loss {np.mean(losses):.4f}  val ADE {metrics['ade']:.4f} FDE {metrics['fde']:.4f}"
              f"  {time.monotonic() - start:.0f} s{'  *' if improved else ''}", flush=True)
        if improved:
            best_score, best_epoch, best_metrics = score, epoch, metrics
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
            export(model, args.out, f"{held_out}; agent frame, epoch {epoch} (training still running)")
    total = time.monotonic() - start
    model.load_state_dict(best_state)
    augment = "none" if args.augment == "none" else "mirror"
    trained_on = (f"{held_out}; agent frame, K {args.neighbours}; best epoch {best_epoch} of {epoch} run "
                  f"({total / 60:.1f} min), val ADE {best_metrics['ade']:.4f} m FDE {best_metrics['fde']:.4f} m (f32; "
                  f"residual base alone {cv['ade']:.4f} / {cv['fde']:.4f}); seed {args.seed}, augment {augment} "
                  f"(turn {args.turn_jitter} deg, scale {args.scale_jitter}, noise {args.noise} m), batch {args.batch}, lr {args.lr} {args.lr_schedule}, "
                  f"weight decay {args.weight_decay}, ade weight {args.ade_weight}, {args.loss_weights} loss weights")
    export(model, args.out, trained_on)
    half = evaluate_egos(speed_up(load_weights(args.out)), val_egos)
    print(f"best epoch {best_epoch}: val ADE {best_metrics['ade']:.4f} FDE {best_metrics['fde']:.4f} (f32); "
          f"f16 file val ADE {half['ade']:.4f} FDE {half['fde']:.4f}; residual base alone {cv['ade']:.4f} / "
          f"{cv['fde']:.4f}", flush=True)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes); training time {total:.0f} s, {epoch} epochs",
          flush=True)
    return 0


# --------------------------------------------------------------------------
# CLI


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="eth_ucy", choices=tuple(DATASET_N_MAX),
                   help="every data set's windows are the engine's, exported with `streetcross export-windows`")
    p.add_argument("--scene", choices=SCENES + ("all",), help="eth_ucy: the held-out scene")
    p.add_argument("--windows-dir", type=Path, default=REPO / "target" / "windows",
                   help="where the engine's exported windows are cached")
    p.add_argument("--variant", default="ia_tcnn", choices=("ia_tcnn", "ia_linconv", "ia_drestcnn"))
    p.add_argument("--epochs", type=int, default=1000, help="upper bound; --minutes usually stops first")
    p.add_argument("--minutes", type=float, default=6.0, help="wall-clock training budget")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-max", type=int, default=None,
                   help="default 80 for eth_ucy (every agent of every window: max 79), 32 for lcas (max 23), "
                        "96 for dut (max 93)")
    p.add_argument("--origin", default="centroid", choices=("centroid", "robot"))
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate (SPEC: 5e-4)")
    p.add_argument("--weight-decay", type=float, default=0.0, help="AdamW decoupled weight decay (0: Adam)")
    p.add_argument("--clip", type=float, default=1.0, help="gradient-norm clipping")
    p.add_argument("--augment", default="rot", choices=("none", "rot"),
                   help="rot: random rotation + flip of whole scenes (heading too, for pose)")
    p.add_argument("--residual-base", default="constant_velocity", choices=("constant_velocity", "last_position"),
                   help="config residual_base: what the predicted offsets are added to")
    p.add_argument("--input-scale", type=float, default=1.0, help="config input_scale")
    p.add_argument("--init", default="scaled", choices=("scaled", "torch"),
                   help="scaled: see init_scaled; torch: the modules' default init")
    p.add_argument("--filters", type=int, default=128)
    p.add_argument("--kernel", type=int, default=30)
    p.add_argument("--frame", default="agent", choices=("agent", "scene"),
                   help="agent: one sequence per agent in its own frame (SPEC 'Agent frame'); scene: the paper's")
    p.add_argument("--neighbours", type=int, default=7, help="agent frame: K nearest neighbours")
    p.add_argument("--turn-jitter", type=float, default=0.0, help="agent frame: sd of a random turn, degrees")
    p.add_argument("--scale-jitter", type=float, default=0.0, help="agent frame: scale by U(1-j, 1+j)")
    p.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"),
                   help="agent frame: cosine: lr falls from --lr to 0 over --epochs")
    p.add_argument("--loss-weights", default="fixed", choices=("fixed", "learned"),
                   help="agent frame: fixed: L_p + L_valid (+ L_g); learned: SPEC's exp(-s) L + s, which runs "
                        "away to minus infinity once the NLL turns negative (input_scale < 1 or sharp predictions)")
    p.add_argument("--noise", type=float, default=0.0, help="agent frame: observation noise up to this sd, metres")
    p.add_argument("--ade-weight", type=float, default=0.0, help="agent frame: weight of a mean-distance term")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--data", type=Path, default=None,
                   help="data root holding eth_ucy/ (default: shared data); scenarios: the data set's folder")
    p.add_argument("--out", type=Path, default=None, help="default weights/eth_ucy/<scene>/<variant>.safetensors")
    args = p.parse_args(argv)
    if args.n_max is None:
        args.n_max = DATASET_N_MAX[args.dataset]
    if args.dataset == "scenarios" and args.data is None:
        p.error("--dataset scenarios needs --data D (a simulated crossing data set)")
    if args.dataset == "eth_ucy":
        if args.scene is None:
            p.error("--dataset eth_ucy needs --scene")
        if args.scene == "all":
            return args
        if args.out is None:
            args.out = REPO / "weights" / "eth_ucy" / args.scene / f"{args.variant}.safetensors"
    else:
        if args.scene is not None:
            p.error(f"--scene is for eth_ucy; {args.dataset} has fixed train/val/test splits")
        if args.out is None:
            args.out = REPO / "weights" / args.dataset / f"{args.variant}.safetensors"
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.dataset == "eth_ucy" and args.scene == "all":
        root = args.out or REPO / "weights" / "eth_ucy"
        for scene in SCENES:
            one = argparse.Namespace(**{**vars(args), "scene": scene,
                                        "out": root / scene / f"{args.variant}.safetensors"})
            train_one(one)
        return 0
    return train_one(args)


def train_one(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed + 1)
    t0 = time.monotonic()
    if args.dataset == "eth_ucy":
        root = ((args.data or default_data_root()) / "eth_ucy").resolve()  # the export runs in the repo
        train, meta = exported_windows("eth_ucy", "train", args.n_max, args.windows_dir, root, args.scene)
        val, _ = exported_windows("eth_ucy", "val", args.n_max, args.windows_dir, root, args.scene)
        profile, t_obs, t_pred = meta["profile"], int(meta["t_obs"]), int(meta["t_pred"])
        min_scored = ETH_UCY_MIN_SCORED  # the files hold every window (min_scored 0); val is scored as evaluated
        name = args.scene
        held_out = (f"eth_ucy leave-one-out, held-out scene {args.scene}: trained on {args.scene}/train "
                    f"({len(train)} windows), selected on {args.scene}/val")
    else:
        train, meta = exported_windows(args.dataset, "train", args.n_max, args.windows_dir, args.data)
        val, _ = exported_windows(args.dataset, "val", args.n_max, args.windows_dir, args.data)
        profile, t_obs, t_pred = meta["profile"], int(meta["t_obs"]), int(meta["t_pred"])
        min_scored = int(meta["min_scored"])
        name = args.dataset
        held_out = (f"{args.dataset}: trained on the engine's train split ({len(train)} windows, "
                    f"{meta['split_rule']}), selected on its val split")
    train = train.subset(train.future_mask.reshape(len(train), -1).any(1))  # something to predict
    if args.frame == "agent":
        return train_agent(args, train, val, profile, t_obs, t_pred, min_scored, held_out, name)
    print(f"{name}: train {len(train)} windows (N_max {args.n_max}, at most {int(train.seen.max())} agents in "
          f"slots, {meta['dropped_agents']} agents dropped by the export); "
          f"val {len(val)} windows; loaded in {time.monotonic() - t0:.1f} s", flush=True)

    config = IATCNNConfig(profile=profile, n_max=args.n_max, t_obs=t_obs, t_pred=t_pred, variant=args.variant,
                          filters=args.filters, origin=args.origin, input_scale=args.input_scale, residual=True,
                          residual_base=args.residual_base)
    model = speed_up(IATCNN(config))
    if args.init == "scaled":
        init_scaled(model, args.seed)
    slots_seen = int(min(train.seen.max(), args.n_max))
    silence_unseen_slots(model, slots_seen)
    loss_fn = MotionLoss(profile)
    params = list(model.parameters()) + list(loss_fn.parameters())
    if args.weight_decay > 0:
        optimizer = torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    else:
        optimizer = torch.optim.Adam(params, lr=args.lr)

    best = evaluate(model.eval(), val, min_scored=min_scored)
    print(f"epoch 0: val ADE {best['ade']:.4f} FDE {best['fde']:.4f} "
          f"({best['agents']} agents, {best['windows']} windows)", flush=True)
    best_ade, best_epoch, best_state = math.inf, 0, None
    budget = args.minutes * 60.0
    start = time.monotonic()
    epoch = 0
    out_of_time = False
    while epoch < args.epochs and not out_of_time:
        epoch += 1
        order = rng.permutation(len(train))
        losses = []
        for i in range(0, len(order), args.batch):
            window, mask, future, future_mask = to_tensors(train, order[i : i + args.batch])
            if args.augment == "rot":
                window, future = rotate(window, future, gen)
            losses.append(train_step(model, loss_fn, optimizer, window, mask, future, future_mask, args.clip))
            if time.monotonic() - start > budget:
                out_of_time = True
                break
        metrics = evaluate(model.eval(), val, min_scored=min_scored)
        improved = metrics["ade"] < best_ade
        partial = " (partial epoch)" if out_of_time and i + args.batch < len(order) else ""
        print(f"epoch {epoch}{partial}: train loss {np.mean(losses):.4f}  val ADE {metrics['ade']:.4f} "
              f"FDE {metrics['fde']:.4f}  s_p {loss_fn.s_p.item():.3f}  "
              f"{time.monotonic() - start:.0f} s{'  *' if improved else ''}", flush=True)
        if improved:
            best_ade, best_fde, best_epoch = metrics["ade"], metrics["fde"], epoch
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
            trained_on = (f"{held_out}; epoch {epoch} of "
                          f"{epoch if out_of_time else args.epochs} max, val ADE {best_ade:.4f} m "
                          f"FDE {best_fde:.4f} m (f32); seed {args.seed}, augment {args.augment}, "
                          f"batch {args.batch}, lr {args.lr}")
            export(model, args.out, trained_on)
    total = time.monotonic() - start
    if best_state is not None:
        # Final trained_on with the epoch count actually run; check the f16 file on val.
        model.load_state_dict(best_state)
        trained_on = (f"{held_out}; best epoch {best_epoch} of "
                      f"{epoch} run ({total / 60:.1f} min), val ADE {best_ade:.4f} m FDE {best_fde:.4f} m (f32); "
                      f"seed {args.seed}, augment {args.augment}, batch {args.batch}, lr {args.lr}")
        export(model, args.out, trained_on)
        half = evaluate(speed_up(load_weights(args.out)).eval(), val, min_scored=min_scored)
        print(f"best epoch {best_epoch}: val ADE {best_ade:.4f} FDE {best_fde:.4f} (f32); "
              f"f16 file val ADE {half['ade']:.4f} FDE {half['fde']:.4f}", flush=True)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes); training time {total:.0f} s "
          f"({total / 60:.1f} min), {epoch} epochs", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
