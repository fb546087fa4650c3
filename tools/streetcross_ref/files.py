"""Weight, IO and checkpoint files.

safetensors files are written here rather than with ``safetensors.save_file``
because that writer orders ``__metadata__`` keys differently from run to run,
and golden files must be the same bytes every time. The layout is the
standard one (8-byte little-endian header length, JSON header padded with
spaces to a multiple of 8, tensor data), readable by any safetensors reader.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import torch
from safetensors import safe_open
from torch import Tensor

from .arcp import ARCP
from .attenet import AtteNet
from .config import (
    ARCPConfig,
    AtteNetConfig,
    ConfigError,
    IATCNNConfig,
    NetworkConfig,
    config_from_dict,
    config_from_json,
)
from .ia_tcnn import IATCNN

Model = IATCNN | AtteNet | ARCP

DTYPES = {"f32": torch.float32, "f16": torch.float16, "bf16": torch.bfloat16}
_DTYPE_TAGS = {torch.float32: "F32", torch.float16: "F16", torch.bfloat16: "BF16", torch.int32: "I32"}


def write_safetensors(path: Path, tensors: dict[str, Tensor], metadata: dict[str, str]) -> None:
    """Write tensors (widest dtype first, then by name, so data stays aligned)."""
    order = sorted(tensors, key=lambda name: (-tensors[name].element_size(), name))
    header: dict[str, object] = {"__metadata__": dict(sorted(metadata.items()))}
    blobs, offset = [], 0
    for name in order:
        tensor = tensors[name].detach().cpu().contiguous()
        blob = tensor.reshape(-1).view(torch.uint8).numpy().tobytes()
        header[name] = {
            "dtype": _DTYPE_TAGS[tensor.dtype],
            "shape": list(tensor.shape),
            "data_offsets": [offset, offset + len(blob)],
        }
        blobs.append(blob)
        offset += len(blob)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    Path(path).write_bytes(struct.pack("<Q", len(text)) + text + b"".join(blobs))


def read_safetensors(path: Path) -> tuple[dict[str, Tensor], dict[str, str]]:
    """Tensors and metadata of a safetensors file, through the reference reader."""
    with safe_open(str(path), framework="pt") as f:
        return {name: f.get_tensor(name) for name in f.keys()}, f.metadata() or {}


def stored_weights(model: Model, dtype: str) -> dict[str, Tensor]:
    """The weights rounded to the file's dtype: exactly what a weight file holds.

    IA-TCNN: the state_dict. AtteNet, ARCP: the state_dict without BN's ``num_batches_tracked``.
    """
    tensors = model.weights() if isinstance(model, (AtteNet, ARCP)) else model.state_dict()
    return {name: t.detach().to(DTYPES[dtype]).contiguous() for name, t in tensors.items()}


def write_weights(path: Path, config: NetworkConfig, weights: dict[str, Tensor]) -> None:
    write_safetensors(path, weights, {"config": config.to_json()})


def build_model(config: NetworkConfig) -> Model:
    """The module of a config (AtteNet and ARCP in eval mode: inference-mode batch norm, no dropout)."""
    if isinstance(config, AtteNetConfig):
        return AtteNet(config).eval()
    if isinstance(config, ARCPConfig):
        return ARCP(config).eval()
    if isinstance(config, IATCNNConfig):
        return IATCNN(config)
    # config_from_dict also reads ncp and forest configs, whose models live in ncp.py and forest.py.
    network = config.get("network") if isinstance(config, dict) else type(config).__name__
    raise ConfigError(f"build_model builds IA-TCNN, AtteNet and ARCP, not {network} (see ncp.py, forest.py)")


def load_state(model: Model, tensors: dict[str, Tensor]) -> Model:
    """Strict load of weight-file tensors (AtteNet, ARCP: ``num_batches_tracked`` optional)."""
    if isinstance(model, (AtteNet, ARCP)):
        model.load_weights(tensors)
    else:
        model.load_state_dict(tensors)
    return model


def load_weights(path: Path, dtype: torch.dtype = torch.float32) -> Model:
    """A model from a weight file (any network), its parameters converted to ``dtype``."""
    tensors, metadata = read_safetensors(path)
    model = build_model(config_from_json(metadata["config"])).to(dtype)
    return load_state(model, {name: t.to(dtype) for name, t in tensors.items()})


def save_checkpoint(model: Model, path: Path) -> None:
    """A trainer checkpoint: ``{"config": {...}, "state_dict": {...}}``."""
    torch.save({"config": model.config.to_dict(), "state_dict": model.state_dict()}, path)


def load_checkpoint(path: Path) -> Model:
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    model = build_model(config_from_dict(checkpoint["config"]))
    return load_state(model, checkpoint["state_dict"])


def reference_outputs(
    config: IATCNNConfig, weights: dict[str, Tensor], window: Tensor, mask: Tensor
) -> dict[str, Tensor]:
    """Outputs and trace computed in float64 from the stored weights, returned as float32."""
    model = IATCNN(config).double()
    model.load_state_dict({name: t.double() for name, t in weights.items()})
    with torch.no_grad():
        out = model(window.double(), mask.double(), trace=True)
    return {name: t.float().contiguous() for name, t in out.items()}


def write_io(
    path: Path,
    case: str,
    seed: int,
    weights_name: str,
    window: Tensor,
    mask: Tensor,
    outputs: dict[str, Tensor],
) -> None:
    tensors = {"window": window.float(), "mask": mask.float(), **outputs}
    metadata = {"case": case, "seed": str(seed), "weights": weights_name}
    write_safetensors(path, tensors, metadata)


def attenet_reference_outputs(config: AtteNetConfig, weights: dict[str, Tensor], image: Tensor) -> dict[str, Tensor]:
    """AtteNet's outputs and trace for ``image [B, size, size, 3]``, computed in float64 from
    the stored weights (inference mode), returned as float32."""
    model = AtteNet(config).double().eval()
    model.load_weights({name: t.double() for name, t in weights.items()})
    with torch.no_grad():
        out = model(image.double(), trace=True)
    return {name: t.float().contiguous() for name, t in out.items()}


def write_attenet_io(
    path: Path, case: str, seed: int, weights_name: str, image: Tensor, outputs: dict[str, Tensor]
) -> None:
    tensors = {"image": image.float(), **outputs}
    metadata = {"case": case, "seed": str(seed), "weights": weights_name}
    write_safetensors(path, tensors, metadata)


def arcp_reference_outputs(
    config: ARCPConfig, weights: dict[str, Tensor], inputs: dict[str, Tensor]
) -> dict[str, Tensor]:
    """ARCP's outputs and trace for ``inputs`` (``window``, ``mask`` and/or ``image``, as the
    modalities need), computed in float64 from the stored weights (inference mode), returned as float32."""
    model = ARCP(config).double().eval()
    model.load_weights({name: t.double() for name, t in weights.items()})
    with torch.no_grad():
        out = model(**{name: t.double() for name, t in inputs.items()}, trace=True)
    return {name: t.float().contiguous() for name, t in out.items()}


def write_arcp_io(
    path: Path, case: str, seed: int, weights_name: str, inputs: dict[str, Tensor], outputs: dict[str, Tensor]
) -> None:
    tensors = {**{name: t.float() for name, t in inputs.items()}, **outputs}
    metadata = {"case": case, "seed": str(seed), "weights": weights_name}
    write_safetensors(path, tensors, metadata)
