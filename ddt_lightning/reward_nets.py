"""The reward-network plug-in point: a small base that every learned per-state reward implements.

A :class:`RewardNet` maps flattened states ``[..., D]`` to one reward per state ``[...]``. The
LightningModule, the loss and the diagnostics see only this interface; a config picks the network
by ``class_path`` (``model.reward_net``). :class:`~ddt_lightning.tree.SoftDecisionTree` is the
project's main one.
"""

from __future__ import annotations

import torch
from torch import nn

from ddt_lightning.checks import require_int_at_least


class RewardNet(nn.Module):
    """A learned per-state reward ``r(x)``: ``forward(states [..., D]) -> rewards [...]``.

    Subclasses implement :meth:`forward` (the soft, differentiable reward). A network whose reward
    also has a discrete "hard" reading (a tree's most probable leaf) sets ``has_hard_reward = True``
    and implements :meth:`hard_reward`; for the others the ``*_hard`` metrics are left out.

    Args:
        input_dim: number of features ``D`` of one flattened state (linked from the data by the CLI).
    """

    #: Whether :meth:`hard_reward` is implemented.
    has_hard_reward: bool = False

    def __init__(self, input_dim: int) -> None:
        super().__init__()
        require_int_at_least(input_dim, "input_dim", 1)
        self.input_dim = input_dim

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Soft reward of each state: ``[..., D] -> [...]``."""
        raise NotImplementedError(f"{type(self).__name__} must implement forward(states)")

    def hard_reward(self, states: torch.Tensor) -> torch.Tensor:
        """Discrete reward of each state: ``[..., D] -> [...]``; only where ``has_hard_reward``."""
        raise NotImplementedError(f"{type(self).__name__} has no hard reward (has_hard_reward is False)")
