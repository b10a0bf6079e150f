"""K soft decision trees of one shape as one batched model: every parameter has a leading ensemble dimension.

Member ``k`` computes exactly what a :class:`~ddt_lightning.tree.SoftDecisionTree` with member ``k``'s weights
computes (:meth:`TreeEnsemble.member` and :meth:`TreeEnsemble.from_trees` convert), so one forward pass and one
optimiser step serve all K trees: fitting K small trees costs little more than fitting one.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ddt_lightning.checks import require, require_int_at_least
from ddt_lightning.tree import SoftDecisionTree, leaf_log_probs, mix_bottom_up


class TreeEnsemble(nn.Module):
    """``size`` trees shaped like ``template``: ``forward(states [..., D]) -> rewards [size, ...]``.

    Args:
        template: the tree whose settings (input size, depth, classes, beta and whether it is learned) every member
            shares; its weights are not used.
        size: the number of members ``K >= 1``.
        seed: seeds the members' initial weights, member ``k`` from ``(seed, k)`` alone, so member 0 starts alike
            whatever the size (``None``: torch's global generator).
    """

    def __init__(self, template: SoftDecisionTree, size: int, seed: int | None = None) -> None:
        super().__init__()
        require_int_at_least(size, "ensemble size", 1)
        self.config = dict(template.init_args)
        self.size, self.depth, self.input_dim = size, template.depth, template.input_dim
        self.level_sizes = list(template.level_sizes)
        internal, leaves, classes = template.num_internal, template.num_leaves, template.num_classes
        self.register_buffer("class_values", template.class_values.clone())
        # nn.Linear's default initialisation, uniform in +-1/sqrt(D), and the tree's leaf logits, drawn per member.
        bound = 1 / math.sqrt(self.input_dim)
        weights, biases, leaf_logits = [], [], []
        for k in range(size):
            generator = None if seed is None else torch.Generator().manual_seed(seed * 1_000_003 + k)
            weights.append(torch.empty(internal, self.input_dim).uniform_(-bound, bound, generator=generator))
            biases.append(torch.empty(internal).uniform_(-bound, bound, generator=generator))
            leaf_logits.append(0.01 * torch.randn(leaves, classes, generator=generator))
        self.weight = nn.Parameter(torch.stack(weights))
        self.bias = nn.Parameter(torch.stack(biases))
        self.leaf_logits = nn.Parameter(torch.stack(leaf_logits))
        log_beta = template.log_beta.detach().clone().expand(size).clone()
        if template.learn_beta:
            self.log_beta = nn.Parameter(log_beta)
        else:
            self.register_buffer("log_beta", log_beta)

    @classmethod
    def from_trees(cls, trees: list[SoftDecisionTree]) -> TreeEnsemble:
        """An ensemble whose member ``k`` holds the weights of ``trees[k]`` (trees of one shape)."""
        require(len(trees) >= 1, "trees", "a non-empty list", len(trees))
        shapes = {tuple(sorted(tree.init_args.items())) for tree in trees}
        require(len(shapes) == 1, "trees", "trees of one shape (the same settings)", len(shapes))
        ensemble = cls(trees[0], len(trees))
        with torch.no_grad():
            ensemble.weight.copy_(torch.stack([tree.nodes.weight for tree in trees]))
            ensemble.bias.copy_(torch.stack([tree.nodes.bias for tree in trees]))
            ensemble.leaf_logits.copy_(torch.stack([tree.leaf_logits for tree in trees]))
            ensemble.log_beta.copy_(torch.stack([tree.log_beta for tree in trees]))
        return ensemble

    def member(self, k: int) -> SoftDecisionTree:
        """Member ``k`` as a plain :class:`SoftDecisionTree` (a copy of its weights)."""
        require(0 <= k < self.size, "k", f"a member index in [0, {self.size})", k)
        tree = SoftDecisionTree(**self.config)
        with torch.no_grad():
            tree.nodes.weight.copy_(self.weight[k])
            tree.nodes.bias.copy_(self.bias[k])
            tree.leaf_logits.copy_(self.leaf_logits[k])
            tree.log_beta.copy_(self.log_beta[k])
        return tree

    def node_logits(self, x: torch.Tensor) -> torch.Tensor:
        """Routing logits of every member: ``[..., D] -> [K, ..., num_internal]``."""
        require(x.shape[-1] == self.input_dim, "x.shape[-1]", f"input_dim={self.input_dim}", tuple(x.shape))
        flat = x.reshape(-1, self.input_dim)
        # Computed node-major, [K, num_internal, N], and returned as a transposed view: each node's logits are then
        # contiguous over the states, so the elementwise routing ops after it run over contiguous memory (a K = 5
        # CartPole fit: 1.7x one tree's time, against 2.1x with state-major logits).
        logits = torch.baddbmm(self.bias[:, :, None], self.weight, flat.T.expand(self.size, -1, -1))
        logits = self.log_beta.exp()[:, None, None] * logits
        return logits.transpose(1, 2).reshape(self.size, *x.shape[:-1], logits.shape[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Soft reward of every member: ``[..., D] -> [K, ...]``."""
        leaf_rewards = torch.softmax(self.leaf_logits, dim=-1) @ self.class_values  # [K, L]
        leaf_rewards = leaf_rewards.reshape(self.size, *([1] * (x.dim() - 1)), -1)
        return mix_bottom_up(leaf_rewards, torch.sigmoid(self.node_logits(x)), self.level_sizes)

    def hard_reward(self, x: torch.Tensor) -> torch.Tensor:
        """Hard reward of every member (its most probable leaf's most probable class): ``[..., D] -> [K, ...]``."""
        leaf = leaf_log_probs(self.node_logits(x), self.level_sizes).argmax(dim=-1)  # [K, ...]
        leaf_value = self.class_values[self.leaf_logits.argmax(dim=-1)]  # [K, L]
        return torch.gather(leaf_value, 1, leaf.reshape(self.size, -1)).reshape(leaf.shape)
