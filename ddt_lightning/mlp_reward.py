"""A multilayer-perceptron reward: the neural baseline to the tree, trained by the same module on the same pairs."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ddt_lightning.checks import require, require_choice
from ddt_lightning.reward_nets import RewardNet

#: The hidden layers' activation by name.
ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "gelu": nn.GELU,
                                           "silu": nn.SiLU}
_FLOAT_BYTES = 4


class MLPReward(RewardNet):
    """A fully connected reward ``[..., D] -> [...]``: hidden layers with one activation, then one linear output.

    Its reward is soft only (``has_hard_reward = False``), so the ``*_hard`` metrics and the tree's diagnostics
    are left out for it.

    Args:
        input_dim: number of input features ``D`` (linked from the data by the CLI).
        hidden_sizes: width of each hidden layer, in order (empty: a linear reward).
        activation: the activation after each hidden layer, one of :data:`ACTIVATIONS`.
    """

    has_hard_reward = False

    def __init__(self, input_dim: int, hidden_sizes: Sequence[int] = (64, 64), activation: str = "relu") -> None:
        super().__init__(input_dim)
        hidden_sizes = list(hidden_sizes)
        require(all(isinstance(size, int) and not isinstance(size, bool) and size >= 1 for size in hidden_sizes),
                "hidden_sizes", "a list of integers >= 1", hidden_sizes)
        require_choice(activation, "activation", ACTIVATIONS)
        self.hidden_sizes = hidden_sizes
        widths = [input_dim, *hidden_sizes]
        layers: list[nn.Module] = []
        for width_in, width_out in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(width_in, width_out), ACTIVATIONS[activation]()]
        layers.append(nn.Linear(widths[-1], 1))
        self.layers = nn.Sequential(*layers)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """Reward of each state: ``[..., D] -> [...]``."""
        require(states.shape[-1] == self.input_dim, "states.shape[-1]", f"input_dim={self.input_dim}",
                tuple(states.shape))
        return self.layers(states).squeeze(-1)

    def activation_bytes(self, num_states: int, training: bool) -> int:
        """Peak bytes of one pass over ``num_states`` states: a few ``[states, width]`` tensors per layer.

        Training keeps each hidden layer's linear output and activation for the backward pass, which then holds
        the gradients of the widest layer's two; a pass without gradients holds two consecutive layers at most.
        """
        widest = max([1, *self.hidden_sizes])
        if training:
            floats = 2 * sum(self.hidden_sizes) + 2 * widest + 1
        else:
            floats = 2 * widest + 1
        return _FLOAT_BYTES * num_states * floats
