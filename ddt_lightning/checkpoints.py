"""Loading checkpoints without running code from them."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from ddt_lightning.checks import ConfigError, require


def load_checkpoint(path: str | Path, arg: str = "ckpt_path") -> dict[str, Any]:
    """``torch.load(path, weights_only=True)``: tensors and plain containers only, so loading runs no pickled code.

    Raises:
        ConfigError: for a missing file, a corrupted one, or one that carries arbitrary pickled objects.
    """
    path = Path(path)
    require(path.is_file(), arg, "an existing checkpoint file", str(path))
    try:
        checkpoint = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as error:
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        # torch names the blocked GLOBAL on a line of its own; that is the useful part.
        first_line = next((line for line in lines if "GLOBAL" in line), lines[0] if lines else "")
        raise ConfigError(
            f"{arg} must be a checkpoint of tensors and plain containers (it is loaded with weights_only=True, "
            f"so no code in it runs) but got {str(path)!r}: {first_line}"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ConfigError(f"{arg} must be a readable checkpoint file but got {str(path)!r} ({first_line}).") from None
    require(isinstance(checkpoint, dict) and "state_dict" in checkpoint, arg,
            "a Lightning checkpoint (a dict with a 'state_dict')", str(path))
    return checkpoint
