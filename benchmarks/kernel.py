"""Kernel benchmark: forward + backward states/s of the vectorised tree against the usual implementations.

(a) :class:`~ddt_lightning.tree.SoftDecisionTree`, one matmul for all nodes and a bottom-up mix of leaf rewards;
(b) :class:`RecursiveReferenceTree`, the style common in public DDT code (one ``nn.Linear(D, 1)`` per node,
recursive Python traversal, a product of path probabilities);
(c) an MLP reward net with about the same parameter count, as the dense floor.
"""

from __future__ import annotations

import time

import torch
from torch import nn

from ddt_lightning.tree import SoftDecisionTree

# Float32 agreement between (a) and (b): the same parameters must give the same rewards and gradients.
MATCH_TOLERANCE = 1e-5


class RecursiveReferenceTree(nn.Module):
    """A soft decision tree written node by node, as public DDT code usually is: ``[N, D] -> [N]``."""

    def __init__(self, input_dim: int, depth: int, class_values: torch.Tensor, beta: float = 1.0) -> None:
        super().__init__()
        self.depth = depth
        self.num_internal = 2**depth - 1
        self.node_layers = nn.ModuleList(nn.Linear(input_dim, 1) for _ in range(self.num_internal))
        self.leaf_logits = nn.Parameter(torch.zeros(2**depth, class_values.numel()))
        self.register_buffer("class_values", class_values.clone())
        self.register_buffer("beta", torch.tensor(float(beta)))

    @torch.no_grad()
    def load_from(self, tree: SoftDecisionTree) -> RecursiveReferenceTree:
        """Copy ``tree``'s parameters in (row ``i`` of its node layer is node ``i`` here)."""
        for node, layer in enumerate(self.node_layers):
            layer.weight.copy_(tree.nodes.weight[node : node + 1])
            layer.bias.copy_(tree.nodes.bias[node : node + 1])
        self.leaf_logits.copy_(tree.leaf_logits)
        self.class_values.copy_(tree.class_values)
        self.beta.copy_(tree.beta)
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Soft reward of each state: ``[N, D] -> [N]``."""
        return self._descend(x, 0, torch.ones(x.shape[0], dtype=x.dtype, device=x.device))

    def _descend(self, x: torch.Tensor, node: int, path_prob: torch.Tensor) -> torch.Tensor:
        if node >= self.num_internal:
            leaf_reward = torch.softmax(self.leaf_logits[node - self.num_internal], dim=-1) @ self.class_values
            return path_prob * leaf_reward
        left = torch.sigmoid(self.beta * self.node_layers[node](x).squeeze(-1))
        return self._descend(x, 2 * node + 1, path_prob * left) + self._descend(x, 2 * node + 2, path_prob * (1 - left))


class MLPReward(nn.Module):
    """A one-hidden-layer ReLU reward net: ``[N, D] -> [N]``."""

    def __init__(self, input_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(input_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Reward of each state: ``[N, D] -> [N]``."""
        return self.net(x).squeeze(-1)


def parameter_count(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def matched_mlp(tree: SoftDecisionTree) -> MLPReward:
    """The MLP whose hidden width gives about the tree's parameter count (``(D + 2) H + 1``)."""
    hidden = max(1, round((parameter_count(tree) - 1) / (tree.input_dim + 2)))
    return MLPReward(tree.input_dim, hidden)


def kernel_inputs(input_dim: int, batch: int, seed: int = 0) -> torch.Tensor:
    """States to time on: pixel-like values in [0, 1) for images, standard normal for low-dim features."""
    generator = torch.Generator().manual_seed(seed)
    if input_dim > 16:
        return torch.rand(batch, input_dim, generator=generator)
    return torch.randn(batch, input_dim, generator=generator)


def make_models(input_dim: int, depth: int, seed: int = 0) -> tuple[SoftDecisionTree, RecursiveReferenceTree, MLPReward]:
    """The three models with the tree's parameters loaded into the reference."""
    torch.manual_seed(seed)
    tree = SoftDecisionTree(input_dim, depth, num_classes=2)
    with torch.no_grad():  # leaves away from uniform, so the leaf rewards differ and the check has teeth
        tree.leaf_logits.normal_()
    reference = RecursiveReferenceTree(input_dim, depth, tree.class_values).load_from(tree)
    return tree, reference, matched_mlp(tree)


def forward_backward(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """One forward and backward pass on ``x`` (gradients reset first); returns the rewards."""
    model.zero_grad(set_to_none=True)
    rewards = model(x)
    rewards.sum().backward()
    return rewards


def check_match(tree: SoftDecisionTree, reference: RecursiveReferenceTree, x: torch.Tensor) -> dict[str, float]:
    """Largest differences of rewards and node-weight gradients between (a) and (b); raises above tolerance."""
    tree_rewards = forward_backward(tree, x).detach()
    reference_rewards = forward_backward(reference, x).detach()
    tree_grad = tree.nodes.weight.grad
    reference_grad = torch.cat([layer.weight.grad for layer in reference.node_layers])
    reward_diff = float((tree_rewards - reference_rewards).abs().max())
    # Gradients sum over the batch, so compare them relative to their scale.
    grad_diff = float((tree_grad - reference_grad).abs().max() / reference_grad.abs().max().clamp_min(1e-12))
    leaf_grad_diff = float((tree.leaf_logits.grad - reference.leaf_logits.grad).abs().max()
                           / reference.leaf_logits.grad.abs().max().clamp_min(1e-12))
    worst = max(reward_diff, grad_diff, leaf_grad_diff)
    if not worst <= MATCH_TOLERANCE:
        raise AssertionError(
            f"tree and recursive reference differ: rewards {reward_diff:.2e}, node grads {grad_diff:.2e}, "
            f"leaf grads {leaf_grad_diff:.2e} (tolerance {MATCH_TOLERANCE:.0e})"
        )
    return {"max_abs_reward_diff": reward_diff, "max_rel_node_grad_diff": grad_diff,
            "max_rel_leaf_grad_diff": leaf_grad_diff}


def bench_kernel_case(input_dim: int, depth: int, batch: int, repeats: int, compiled: bool = False) -> dict:
    """States/s of (a), (b), (c) at one setting, timed in interleaved rounds; medians and ratios."""
    tree, reference, mlp = make_models(input_dim, depth)
    x = kernel_inputs(input_dim, batch)
    match = check_match(tree, reference, x)
    models = {"tree": tree, "reference": reference, "mlp": mlp}
    if compiled:
        models["tree_compiled"] = torch.compile(tree)
    for model in models.values():  # warm-up (and compilation)
        forward_backward(model, x)
    times: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(repeats):
        # One round times every model back to back, so load changes hit all of them alike.
        for name, model in models.items():
            start = time.perf_counter()
            forward_backward(model, x)
            times[name].append(time.perf_counter() - start)
    medians = {name: sorted(t)[len(t) // 2] for name, t in times.items()}
    result = {
        "input_dim": input_dim, "depth": depth, "batch": batch, "repeats": repeats,
        "params": {"tree": parameter_count(tree), "reference": parameter_count(reference), "mlp": parameter_count(mlp)},
        "states_per_s": {name: batch / seconds for name, seconds in medians.items()},
        "median_s": medians,
        "speedup_vs_reference": medians["reference"] / medians["tree"],
        "slowdown_vs_mlp": medians["tree"] / medians["mlp"],
        **match,
    }
    if compiled:
        result["compiled_speedup"] = medians["tree"] / medians["tree_compiled"]
    return result


def repeats_for(input_dim: int, depth: int, quick: bool) -> int:
    """Fewer repeats where the reference is slow (deep trees over images), so a full run stays bounded."""
    if quick:
        return 3
    cost = (2**depth) * (input_dim if input_dim > 16 else 16)
    return 5 if cost > 200_000 else 11 if cost > 20_000 else 21


def run_kernel(quick: bool, depths: tuple[int, ...] | None = None, dims: tuple[int, ...] = (2, 784),
               batch: int = 4096, compiled: bool = False) -> list[dict]:
    """Every (input_dim, depth) case of the kernel benchmark."""
    if depths is None:
        depths = (1, 2, 6) if quick else (1, 2, 4, 6, 8, 10)
    return [bench_kernel_case(d, depth, batch, repeats_for(d, depth, quick), compiled) for d in dims for depth in depths]


def thread_study(input_dim: int, depth: int, batch: int, repeats: int, thread_counts: tuple[int, ...] = (1, 2)) -> dict:
    """Tree fwd+bwd seconds at each intra-op thread count, interleaved round by round; medians."""
    tree, _, _ = make_models(input_dim, depth)
    x = kernel_inputs(input_dim, batch)
    previous = torch.get_num_threads()
    times: dict[int, list[float]] = {n: [] for n in thread_counts}
    try:
        for _ in range(repeats + 1):
            for n in thread_counts:
                torch.set_num_threads(n)
                start = time.perf_counter()
                forward_backward(tree, x)
                times[n].append(time.perf_counter() - start)
    finally:
        torch.set_num_threads(previous)
    medians = {n: sorted(t[1:])[len(t[1:]) // 2] for n, t in times.items()}  # round 0 is warm-up
    return {"input_dim": input_dim, "depth": depth, "batch": batch,
            "median_s_by_threads": {str(n): s for n, s in medians.items()}}


def kernel_targets(cases: list[dict]) -> dict[str, object]:
    """The issue's kernel targets, checked on the measured cases (missing settings read ``None``)."""
    by_key = {(c["input_dim"], c["depth"]): c for c in cases}

    def speedup(dim: int, depth: int) -> float | None:
        case = by_key.get((dim, depth))
        return case["speedup_vs_reference"] if case else None

    targets: dict[str, object] = {}
    for dim, wanted in ((784, 6.0), (2, 4.0)):
        value = speedup(dim, 6)
        targets[f"depth6_D{dim}_speedup_ge_{wanted:g}x"] = None if value is None else value >= wanted
    for dim in (2, 784):
        series = [c["speedup_vs_reference"] for c in sorted(cases, key=lambda c: c["depth"]) if c["input_dim"] == dim]
        # Widening: every deeper speed-up at least 90% of the one before (10% allowance for noise).
        targets[f"gap_widens_with_depth_D{dim}"] = (
            all(b >= 0.9 * a for a, b in zip(series, series[1:])) and series[-1] > series[0]
            if len(series) >= 2 else None
        )
    within = [c["slowdown_vs_mlp"] <= 2.0 for c in cases if c["input_dim"] == 784 and c["depth"] <= 8]
    targets["D784_within_2x_of_mlp_depth_le_8"] = all(within) if within else None
    targets["matches_reference_1e-5"] = all(
        max(c["max_abs_reward_diff"], c["max_rel_node_grad_diff"], c["max_rel_leaf_grad_diff"]) <= MATCH_TOLERANCE
        for c in cases
    )
    return targets
