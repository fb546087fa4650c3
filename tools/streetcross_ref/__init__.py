"""PyTorch reference of the streetcross networks: the truth the Rust engine is tested against."""

from .config import ConfigError, IATCNNConfig
from .files import (
    load_checkpoint,
    load_weights,
    read_safetensors,
    reference_outputs,
    save_checkpoint,
    stored_weights,
    write_io,
    write_weights,
)
from .ia_tcnn import IATCNN
from .loss import MotionLoss

__all__ = [
    "ConfigError",
    "IATCNN",
    "IATCNNConfig",
    "MotionLoss",
    "load_checkpoint",
    "load_weights",
    "read_safetensors",
    "reference_outputs",
    "save_checkpoint",
    "stored_weights",
    "write_io",
    "write_weights",
]
