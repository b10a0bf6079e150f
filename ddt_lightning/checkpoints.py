"""Loading checkpoints without running code from them, the trained reward network in one, and writing one."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from ddt_lightning.checks import ConfigError, first_line, require
from ddt_lightning.reward_nets import RewardNet, build_reward_net, reward_net_config

#: Where a DDTRewardModel's state dict keeps its network's weights (the module attribute ``reward_net``).
STATE_PREFIX = "reward_net."
#: How a zip archive starts: every checkpoint torch.save has written since torch 1.6 is one.
ZIP_START = b"PK\x03\x04"
#: torch's legacy format (``_use_new_zipfile_serialization=False``) is a pickle (``\x80``, its protocol) whose first
#: object is this magic number: the LONG1 opcode and its bytes, without the STOP after them.
LEGACY_MAGIC = pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=2)[2:-1]


def load_checkpoint(path: str | Path, arg: str = "ckpt_path") -> dict[str, Any]:
    """``torch.load(path, weights_only=True)``: tensors and plain containers only, so loading runs no pickled code.

    Raises:
        ConfigError: for a missing file, a corrupted one, or one that carries arbitrary pickled objects.
    """
    path = Path(path)
    require(path.is_file(), arg, "an existing checkpoint file", str(path))
    try:
        with path.open("rb") as file:
            start = file.read(32)
        # Another kind of file (a text or YAML file, say) would reach torch's unpickler, which reports it as an
        # unsupported opcode (or a KeyError) with advice to load it with weights_only=False.
        from_torch_save = start.startswith(ZIP_START) or (start.startswith(b"\x80") and LEGACY_MAGIC in start)
        # torch would warn about a TorchScript archive, then advise weights_only=False, which runs its code.
        torchscript = start.startswith(ZIP_START) and is_torchscript_archive(path)
        checkpoint = torch.load(path, weights_only=True, map_location="cpu") \
            if from_torch_save and not torchscript else None
    except pickle.UnpicklingError as error:
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        # torch names the blocked GLOBAL on a line of its own; that is the useful part.
        blocked = next((line for line in lines if "GLOBAL" in line), lines[0] if lines else "")
        raise ConfigError(
            f"{arg} must be a checkpoint of tensors and plain containers (it is loaded with weights_only=True, "
            f"so no code in it runs) but got {str(path)!r} ({blocked.rstrip('.')})."
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise ConfigError(f"{arg} must be a readable checkpoint file but got {str(path)!r} "
                          f"({first_line(error)}).") from None
    if torchscript:
        raise ConfigError(f"{arg} must be a training checkpoint (.ckpt) but got {str(path)!r}, an exported "
                          "TorchScript reward (torch.jit.load reads it).")
    if not from_torch_save:  # raised here: ConfigError is a ValueError, which the handler above would rewrap
        reason = "it is empty" if not start else "it is neither a zip archive nor a legacy torch pickle"
        raise ConfigError(f"{arg} must be a checkpoint file written by torch.save but got {str(path)!r} ({reason}).")
    require(isinstance(checkpoint, dict) and "state_dict" in checkpoint, arg,
            "a Lightning checkpoint (a dict with a 'state_dict')", str(path))
    return checkpoint


def is_torchscript_archive(path: Path) -> bool:
    """Whether a zip archive is a TorchScript module (``torch.jit.save``): it holds the module's ``code/``."""
    try:
        with zipfile.ZipFile(path) as archive:
            return any(name.split("/")[1:2] == ["code"] for name in archive.namelist())
    except zipfile.BadZipFile:
        return False  # a truncated checkpoint: torch.load says what is wrong with it


def reward_net_config_of(checkpoint: dict[str, Any], path: str | Path, arg: str = "ckpt_path") -> dict[str, Any]:
    """The ``{"class_path", "init_args"}`` of a :class:`~ddt_lightning.module.DDTRewardModel` checkpoint's network.

    Raises:
        ConfigError: for a checkpoint without one (another model's, or the first release's, which held the tree's
            settings directly), or one naming a class that is not an imported RewardNet subclass.
    """
    config = (checkpoint.get("hyper_parameters") or {}).get("reward_net")
    if not (isinstance(config, dict) and isinstance(config.get("class_path"), str)
            and isinstance(config.get("init_args", {}), dict)):
        raise ConfigError(f"{arg} must be a checkpoint with a model.reward_net (written by this version of "
                          f"ddt-lightning; refit it) but got {str(path)!r}.")
    return config


def reward_net_from_checkpoint(checkpoint: dict[str, Any], path: str | Path = "the checkpoint",
                               arg: str = "ckpt_path") -> RewardNet:
    """The trained network of a :class:`~ddt_lightning.module.DDTRewardModel` checkpoint (from :func:`load_checkpoint`).

    Built from the checkpoint's ``reward_net`` hyperparameters, then given the ``reward_net.*`` weights.

    Raises:
        ConfigError: as :func:`reward_net_config_of`, or when the weights do not fit the network.
    """
    net = build_reward_net(reward_net_config_of(checkpoint, path, arg), arg=f"{arg}'s model.reward_net")
    weights = {key[len(STATE_PREFIX):]: value for key, value in checkpoint["state_dict"].items()
               if key.startswith(STATE_PREFIX)}
    try:
        net.load_state_dict(weights)
    except RuntimeError as error:
        details = " ".join(line.strip() for line in str(error).splitlines() if line.strip())
        raise ConfigError(f"{arg} must be a checkpoint whose weights fit its model.reward_net but got "
                          f"{str(path)!r} ({details.rstrip('.')}).") from None
    return net


def write_reward_checkpoint(path: str | Path, net: RewardNet, data_config: dict[str, Any], lr: float,
                            weight_decay: float) -> None:
    """A checkpoint of ``net`` in the layout ``fit`` writes, readable by ``load_reward``, ``explain`` and ``policy``.

    ``data_config`` is the ``{"class_path", "init_args"}`` of the data ``net`` was trained on; ``lr`` and
    ``weight_decay`` are recorded as the model's hyperparameters.
    """
    checkpoint = {
        "state_dict": {f"{STATE_PREFIX}{key}": value for key, value in net.state_dict().items()},
        "hyper_parameters": {"reward_net": reward_net_config(net), "lr": lr, "weight_decay": weight_decay,
                             "balance_penalty": 0.0},
        # LightningCLI's layout of the data module's settings, which load_reward reads back.
        "datamodule_hyper_parameters": {"_class_path": data_config["class_path"],
                                        **(data_config.get("init_args") or {})},
    }
    torch.save(checkpoint, path)
