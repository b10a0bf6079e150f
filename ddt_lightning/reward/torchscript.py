"""Writing a learned reward as a TorchScript file that needs only torch: raw observations in, rewards out."""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from ddt_lightning.checks import require
from ddt_lightning.reward.loading import LearnedReward, require_hard_reward

# torch 2.14 deprecates TorchScript in favour of torch.export; the issue asks for a file that plain torch.jit.load
# reads, so exactly these warnings are silenced around the calls that write one (tracing a module warns twice).
_DEPRECATIONS = (r"`torch\.jit\.trace` is deprecated", r"`torch\.jit\.trace_method` is deprecated",
                 r"`torch\.jit\.save` is deprecated")
# Argument checks such as `x.shape[-1] == input_dim` compare sizes, which are tensors while tracing; they hold for
# the example, and the trace is checked on another batch size below.
_SIZE_CHECKS = r"Converting a tensor to a Python boolean might cause the trace to be incorrect"
# Observations the trace is checked on: a batch size other than the example's, values of a pixel's range.
_CHECK_BATCH, _CHECK_SCALE = 3, 255.0


class ObservationReward(nn.Module):
    """The reward of raw env observations: the data's feature map, then the net (soft, or hard with ``hard``)."""

    def __init__(self, reward: LearnedReward, hard: bool = False) -> None:
        super().__init__()
        require_hard_reward(reward.net, hard)
        # A copy without gradients: the file's rewards carry no autograd history, and the caller's net is untouched.
        self.net, self.hard = copy.deepcopy(reward.net).requires_grad_(False), hard
        self.features = reward.features

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """``[B, *obs_shape] -> [B]``."""
        features = self.features(observations)
        return self.net.hard_reward(features) if self.hard else self.net(features)


def export(reward: LearnedReward, path: str | os.PathLike, hard: bool = False) -> Path:
    """Write ``reward`` as TorchScript: ``torch.jit.load(path)(observations [B, *obs_shape]) -> rewards [B]``.

    The file holds the data's feature map (the feature selection, or the image normalisation) and the net, traced on
    the CPU; loading it needs torch alone. Observations go in as the env gives them, in any dtype: they are
    converted as the data converted them.

    Raises:
        ConfigError: for ``hard`` on a net without a hard reward, or a reward whose data come from no env.
    """
    module = ObservationReward(reward, hard).eval()
    shape = reward.observation_shape
    if shape is None:
        reward.features(torch.zeros(1))  # fails, saying that the data come from no env
    # float64, so that the trace records the conversion to the net's float32, which every other dtype needs too.
    example = torch.zeros(2, *shape, dtype=torch.float64)
    check = torch.rand(_CHECK_BATCH, *shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(), torch.no_grad():
        for message in _DEPRECATIONS:
            warnings.filterwarnings("ignore", message=message, category=FutureWarning,
                                    module=r"torch\.jit\._(trace|serialization)\Z")
        warnings.filterwarnings("ignore", message=_SIZE_CHECKS, category=torch.jit.TracerWarning)
        traced = torch.jit.trace(module, example)
        check = check * _CHECK_SCALE
        require(torch.equal(traced(check), module(check)), "reward", "a net whose trace holds for other batch "
                "sizes and values (no branches on them)", type(reward.net).__name__)
        torch.jit.save(traced, str(path))
    return path
