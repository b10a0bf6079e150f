"""The differentiable (soft) decision tree reward model, in plain torch.

Internal nodes are numbered breadth-first: node ``i`` has children ``2i+1`` (left)
and ``2i+2`` (right); leaves are numbered left to right.  Node ``i`` sends a state
left with probability ``sigmoid(beta * (x . w_i + b_i))``.  Leaf ``l`` holds a
softmax ``Q^l`` over ``C`` reward classes with values ``R``; the soft reward is
``sum_l P^l(x) * (Q^l . R)``, with ``P^l`` the product of routing probabilities on
the path to leaf ``l``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ddt_lightning.checks import require, require_int_at_least, require_positive
from ddt_lightning.memory import require_memory
from ddt_lightning.node_affine import node_affine
from ddt_lightning.reward_nets import RewardNet

# Peak intermediate tensors of one pass, in units of one [states, internal nodes] float32 tensor: forward and
# backward of the soft reward; a no-grad pass of the soft and then the hard reward (the hard one's top-down path
# tensors dominate); the balance penalty's extra. Measured on the CPU at depths 11 to 17 over 1,280 states
# (4.3 to 6.5, 5.5 to 7.3, and for the penalty's log-space shares 11.2 to 11.6 by peak RSS at depths 14 and 16),
# rounded up: an estimate that errs on the side of refusing.
_TRAINING_ACTIVATIONS = 7
_EVAL_ACTIVATIONS = 8
_BALANCE_PENALTY_ACTIVATIONS = 12
_FLOAT_BYTES = 4


def reward_class_values(
    num_classes: int, reward_range: Sequence[float] = (0.0, 1.0), reward_values: Sequence[float] | None = None
) -> torch.Tensor:
    """Return the reward value of each class: ``reward_values`` if given, else evenly spaced over the range."""
    if reward_values is not None:
        values = [float(v) for v in reward_values]
        require(len(values) >= 2, "reward_values", "a list of at least 2 numbers", list(reward_values))
        require(all(math.isfinite(v) for v in values), "reward_values", "finite numbers", list(reward_values))
        return torch.tensor(values, dtype=torch.float32)
    require_int_at_least(num_classes, "num_classes", 2)
    require(len(reward_range) == 2, "reward_range", "a pair [r_min, r_max]", list(reward_range))
    r_min, r_max = float(reward_range[0]), float(reward_range[1])
    require(r_min < r_max, "reward_range", "[r_min, r_max] with r_min < r_max", [r_min, r_max])
    return torch.linspace(r_min, r_max, num_classes)


def leaf_log_probs(logits: torch.Tensor, level_sizes: Sequence[int]) -> torch.Tensor:
    """Log-probability of reaching each leaf from routing logits: ``[..., num_internal] -> [..., num_leaves]``.

    Accumulated level by level in log space (``logsigmoid`` of the logits), so deep trees do not underflow the
    way a plain product of probabilities does.
    """
    # One split into levels, not a slice per level: each slice's backward would fill a zero
    # gradient the size of all nodes, making the backward pass O(depth * nodes) per state.
    log_left = F.logsigmoid(logits).split(list(level_sizes), dim=-1)
    log_right = F.logsigmoid(-logits).split(list(level_sizes), dim=-1)
    path = torch.zeros_like(logits[..., :1])
    for level_left, level_right in zip(log_left, log_right):
        # Interleave (left, right) so child positions are 2p and 2p+1 on the next level.
        path = torch.stack((path + level_left, path + level_right), dim=-1).flatten(-2)
    return path


def mix_bottom_up(leaf_values: torch.Tensor, left_probs: torch.Tensor, level_sizes: Sequence[int]) -> torch.Tensor:
    """``sum_l P^l(x) v_l`` from left-routing probabilities ``[..., num_internal]`` and leaf values ``[..., L]``.

    ``leaf_values`` broadcasts against the states' dims (``[L]`` for one tree, ``[K, 1, L]`` for an ensemble).
    """
    # Bottom-up: a node's value is its children's values mixed by its routing probability, and the
    # reward is the root's value. That is the same sum, without the [..., num_leaves] path tensor or
    # any exp/log: about half the memory traffic of path_probs(x) @ leaf_rewards().
    value = leaf_values
    for level_left in reversed(left_probs.split(list(level_sizes), dim=-1)):
        left_value, right_value = value.unflatten(-1, (-1, 2)).unbind(-1)
        value = right_value + level_left * (left_value - right_value)
    return value.squeeze(-1)


class SoftDecisionTree(RewardNet):
    """A complete binary soft decision tree of ``depth`` whose leaves are distributions over reward classes.

    Args:
        input_dim: number of input features ``D`` (images are flattened by the caller).
        depth: tree depth ``d >= 1``; the tree has ``2^d - 1`` internal nodes and ``2^d`` leaves.
        num_classes: number of reward classes ``C`` (ignored when ``reward_values`` is given).
        reward_range: ``[r_min, r_max]``; class values are ``C`` evenly spaced values over it.
        reward_values: explicit class values, overriding ``num_classes`` and ``reward_range``.
        beta: routing inverse temperature, ``> 0``.
        learn_beta: learn ``beta`` (kept positive through a log parametrisation) instead of fixing it.
    """

    def __init__(
        self,
        input_dim: int,
        depth: int = 2,
        num_classes: int = 2,
        reward_range: Sequence[float] = (0.0, 1.0),
        reward_values: Sequence[float] | None = None,
        beta: float = 1.0,
        learn_beta: bool = False,
    ) -> None:
        super().__init__(input_dim)
        require_int_at_least(depth, "depth", 1)
        require_positive(beta, "beta")
        values = reward_class_values(num_classes, reward_range, reward_values)
        # Before allocating: a tree too deep for memory fails here in one line, not in the allocator.
        require_memory({"its parameters": self.construction_bytes(input_dim, depth, values.numel())}, "depth",
                       f"a depth-{depth} tree over input size {input_dim}", str(depth))
        self.depth = depth
        self.num_internal = 2**depth - 1
        self.num_leaves = 2**depth
        self.level_sizes = [2**level for level in range(depth)]
        self.register_buffer("class_values", values)
        # All node logits in one matmul: row i of the weight is node i's w_i.
        self.nodes = nn.Linear(input_dim, self.num_internal)
        self.leaf_logits = nn.Parameter(0.01 * torch.randn(self.num_leaves, values.numel()))
        log_beta = torch.tensor(math.log(beta), dtype=torch.float32)
        if learn_beta:
            self.log_beta = nn.Parameter(log_beta)
        else:
            self.register_buffer("log_beta", log_beta)
        # Depth of each internal node, for the balance penalty's 2^-depth weights.
        # Counted, not floor(log2(i + 1)): float32 rounds log2(2^k - 1) up to k from depth 22 on.
        node_depth = torch.arange(depth).repeat_interleave(torch.tensor(self.level_sizes)).float()
        self.register_buffer("node_depth", node_depth)

    has_hard_reward = True

    @staticmethod
    def construction_bytes(input_dim: int, depth: int, num_classes: int) -> int:
        """Bytes the constructor allocates: parameters, buffers and the temporaries that initialise them."""
        internal, leaves = 2**depth - 1, 2**depth
        parameters = internal * (input_dim + 1) + leaves * num_classes + 1
        buffers = internal + num_classes + 1  # node_depth, class_values, log_beta
        temporaries = 3 * internal + leaves * num_classes  # node_depth: int64 levels, a float copy; leaf randn
        return _FLOAT_BYTES * (parameters + buffers + temporaries)

    def activation_bytes(self, num_states: int, training: bool) -> int:
        """Peak bytes of one pass over ``num_states`` states: a few ``[states, internal nodes]`` tensors."""
        per_node_tensor = _FLOAT_BYTES * num_states * self.num_internal
        return (_TRAINING_ACTIVATIONS if training else _EVAL_ACTIVATIONS) * per_node_tensor

    def balance_penalty_bytes(self, num_states: int) -> int:
        """Extra peak bytes of :meth:`balance_penalty` (forward and backward) over ``num_states`` states."""
        return _BALANCE_PENALTY_ACTIVATIONS * _FLOAT_BYTES * num_states * self.num_internal

    @property
    def num_classes(self) -> int:
        """Number of reward classes ``C``."""
        return self.class_values.numel()

    @property
    def beta(self) -> torch.Tensor:
        """The (positive) routing inverse temperature."""
        return self.log_beta.exp()

    @property
    def learn_beta(self) -> bool:
        """Whether ``beta`` is a learnable parameter."""
        return isinstance(self.log_beta, nn.Parameter)

    def node_logits(self, x: torch.Tensor) -> torch.Tensor:
        """Routing logits ``beta * (x . w_i + b_i)``: ``[..., D] -> [..., num_internal]``."""
        require(x.shape[-1] == self.input_dim, "x.shape[-1]", f"input_dim={self.input_dim}", tuple(x.shape))
        flat = x.reshape(-1, self.input_dim)
        logits = node_affine(flat, self.nodes.weight, self.nodes.bias)
        return self.beta * logits.reshape(*x.shape[:-1], self.num_internal)

    def routing_probs(self, x: torch.Tensor) -> torch.Tensor:
        """Probability of going left at each internal node: ``[..., D] -> [..., num_internal]``."""
        return torch.sigmoid(self.node_logits(x))

    def path_log_probs(self, x: torch.Tensor) -> torch.Tensor:
        """Log-probability of reaching each leaf: ``[..., D] -> [..., num_leaves]``.

        Accumulated level by level in log space (``logsigmoid`` of the logits), so
        deep trees do not underflow the way a plain product of probabilities does.
        """
        return leaf_log_probs(self.node_logits(x), self.level_sizes)

    def path_probs(self, x: torch.Tensor) -> torch.Tensor:
        """Probability of reaching each leaf: ``[..., D] -> [..., num_leaves]``; sums to 1 over leaves."""
        return self.path_log_probs(x).exp()

    def leaf_distributions(self) -> torch.Tensor:
        """Each leaf's class distribution ``Q^l``: ``[num_leaves, C]``."""
        return torch.softmax(self.leaf_logits, dim=-1)

    def leaf_rewards(self) -> torch.Tensor:
        """Each leaf's expected reward ``Q^l . R``: ``[num_leaves]``."""
        return self.leaf_distributions() @ self.class_values

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Soft reward ``sum_l P^l(x) (Q^l . R)``: ``[..., D] -> [...]``."""
        return mix_bottom_up(self.leaf_rewards(), self.routing_probs(x), self.level_sizes)

    def hard_reward(self, x: torch.Tensor) -> torch.Tensor:
        """Value of the most probable class of the most probable leaf: ``[..., D] -> [...]``."""
        leaf = self.path_log_probs(x).argmax(dim=-1)
        leaf_class_value = self.class_values[self.leaf_logits.argmax(dim=-1)]
        return leaf_class_value[leaf]

    def balance_penalty(self, x: torch.Tensor) -> torch.Tensor:
        """Frosst & Hinton's penalty ``-sum_i 2^-depth_i * 0.5 (log a_i + log(1 - a_i))`` over a batch ``[N, D]``.

        ``a_i`` is the path-probability-weighted mean of node ``i``'s left-routing
        probability; it is clamped away from 0 and 1 so the logs stay finite.
        """
        x = x.reshape(-1, self.input_dim)
        logits = self.node_logits(x)
        # Each state's share of the batch's mass reaching node i, as a softmax of log reaches: exact also where the
        # batch reaches a node with almost no mass (a floor on a plain sum of reaches would scale its a_i down).
        shares = torch.softmax(self.node_reach(leaf_log_probs(logits, self.level_sizes), log=True), dim=0)
        alpha = (shares * torch.sigmoid(logits)).sum(0)
        alpha = alpha.clamp(1e-6, 1 - 1e-6)
        weights = torch.pow(2.0, -self.node_depth)
        return -(weights * 0.5 * (alpha.log() + (1 - alpha).log())).sum()

    def node_reach(self, leaf_probs: torch.Tensor, log: bool = False) -> torch.Tensor:
        """Probability of reaching each internal node from the leaf path probabilities ``[N, L]`` (with ``log``, both
        are log-probabilities)."""
        reaches = []
        level_probs = leaf_probs
        for _ in range(self.depth):
            pairs = level_probs.unflatten(-1, (-1, 2))
            level_probs = pairs.logsumexp(-1) if log else pairs.sum(-1)
            reaches.append(level_probs)
        # reaches[k] holds level depth-1-k; concatenate root first for breadth-first order.
        return torch.cat(reaches[::-1], dim=-1)
