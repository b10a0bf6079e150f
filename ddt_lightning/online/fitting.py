"""Fitting the round's tree and its bootstrap ensemble together: one batched model, one optimiser, full batches.

Member 0 is the round's reward, fit on every label; members ``1..K`` are fit on bootstrap resamples of the labels
(as resampling counts, the loss's pair weights). The loss is the sum of the members' losses, so each member's
gradient is its own loss's; Adam's update (weight decay included) is elementwise, so members sharing one optimiser
train exactly as if each had its own.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import torch

from ddt_lightning.checks import require_int_at_least, require_non_negative, require_positive
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.online.ensemble import TreeEnsemble
from ddt_lightning.preference import bradley_terry_loss


@dataclass(frozen=True)
class FitSettings:
    """Each round's fit: ``steps`` full-batch Adam steps (warm-started from the last round's weights)."""

    steps: int = 300
    lr: float = 0.01
    weight_decay: float = 0.001

    def __post_init__(self) -> None:
        require_int_at_least(self.steps, "fit.steps", 1)
        require_positive(self.lr, "fit.lr")
        require_non_negative(self.weight_decay, "fit.weight_decay")


def pair_batch(trajectories: TrajectorySet, pairs: PreferencePairs) -> dict[str, torch.Tensor]:
    """All pairs as one batch over their distinct states: ``states [S, D]`` (flattened, each once), ``step_counts``
    (sparse ``[2M, S]``: how many steps of snippet ``2m + side`` are state ``s``), its transpose ``step_counts_t``
    and ``labels [M]``.

    Snippets of one pool overlap (CartPole: 2,000 pairs of 20-step snippets visit about 12,000 distinct states
    in 80,000 steps), so every member scores each distinct state once, and the snippet returns are one sparse
    product with the rewards rather than a gather of every step of every member.
    """
    state_ids, mask = trajectories.snippet_steps(pairs.trajectory, pairs.start, pairs.length, pairs.max_length)
    distinct, index = torch.unique(state_ids, return_inverse=True)
    snippets = mask.shape[:-1].numel()
    snippet = torch.arange(snippets).reshape(mask.shape[:-1])[..., None].expand_as(mask)
    rows, columns = snippet[mask], index[mask]
    shape = (snippets, distinct.numel())
    return {"states": trajectories.states[distinct].flatten(start_dim=1), "labels": pairs.labels,
            "step_counts": count_matrix(rows, columns, shape), "step_counts_t": count_matrix(columns, rows, shape[::-1])}


def count_matrix(rows: torch.Tensor, columns: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """A sparse CSR matrix of ``shape`` holding, at each (row, column), how often the pair occurs in the inputs."""
    entries = torch.sparse_coo_tensor(torch.stack((rows, columns)), torch.ones(rows.numel()), shape,
                                      check_invariants=True).coalesce()
    with warnings.catch_warnings():
        # torch calls its CSR layout beta on first use; matrix products with a dense right side are all we use.
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return entries.to_sparse_csr()


class ConstantSparseProduct(torch.autograd.Function):
    """``matrix @ dense`` for a constant sparse ``matrix`` whose transpose is given, differentiable in ``dense``."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, dense: torch.Tensor, matrix: torch.Tensor,
                transpose: torch.Tensor) -> torch.Tensor:
        """The product, keeping the transpose for the backward pass."""
        ctx.transpose = transpose
        return matrix @ dense

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        """``transpose @ grad``: torch's own backward of a CSR product transposes the matrix on every step, which
        made a CartPole fit 2-3x slower; the transpose is built once by :func:`pair_batch` instead."""
        return ctx.transpose @ grad, None, None


def bootstrap_weights(num_pairs: int, members: int, generator: torch.Generator) -> torch.Tensor:
    """Row 0 all ones (every label once), rows ``1..members-1`` bootstrap resampling counts: ``[members, M]``."""
    draws = torch.randint(num_pairs, (members - 1, num_pairs), generator=generator)
    counts = torch.zeros(members - 1, num_pairs).scatter_add_(1, draws, torch.ones(members - 1, num_pairs))
    return torch.cat((torch.ones(1, num_pairs), counts))


def member_returns(ensemble: TreeEnsemble, batch: dict[str, torch.Tensor], hard: bool = False) -> torch.Tensor:
    """Every member's predicted snippet returns of a :func:`pair_batch`: ``[K, M, 2]``."""
    if hard:
        return member_hard_returns(ensemble, batch)
    rewards = ensemble(batch["states"])  # [K, S]
    returns = ConstantSparseProduct.apply(rewards.T.contiguous(), batch["step_counts"], batch["step_counts_t"])
    return returns.T.reshape(rewards.shape[0], -1, 2)


def member_hard_returns(ensemble: TreeEnsemble, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Every member's hard snippet returns of a :func:`pair_batch`, the same for any step order: ``[K, M, 2]``."""
    values = ensemble.class_values  # [C]
    rewards = ensemble.hard_reward(batch["states"])  # [K, S], each a class value
    members, states = rewards.shape
    # Steps counted per class (exact: integers), then weighted by the class values in one fixed order, so two snippets
    # that visit the same classes as often tie exactly; a sum of the values in their steps' order could round apart.
    one_hot = (rewards[..., None] == values).to(values.dtype)  # [K, S, C]
    counts = batch["step_counts"] @ one_hot.transpose(0, 1).reshape(states, -1)  # [2M, K*C]
    returns = (counts.reshape(-1, members, values.numel()) * values).sum(-1)  # [2M, K]
    return returns.T.reshape(members, -1, 2)


def ensemble_loss(ensemble: TreeEnsemble, batch: dict[str, torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
    """The sum over members of each member's weighted Bradley-Terry loss (weights ``[K, M]``)."""
    returns = member_returns(ensemble, batch)
    members = weights.shape[0]
    # Each member's weights summing to 1 make the one weighted mean (1/K) times the sum of the members' means.
    shares = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
    labels = batch["labels"].expand(members, -1)
    return members * bradley_terry_loss(returns[..., 0].flatten(), returns[..., 1].flatten(), labels.flatten(),
                                        shares.flatten())


def fit_ensemble(ensemble: TreeEnsemble, batch: dict[str, torch.Tensor], weights: torch.Tensor,
                 settings: FitSettings) -> dict[str, float]:
    """Fit every member on the batch with its weights; returns the final loss (member 0's) and the seconds taken."""
    started = time.perf_counter()
    optimizer = torch.optim.Adam(ensemble.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    ensemble.train()
    for _ in range(settings.steps):
        optimizer.zero_grad(set_to_none=True)
        loss = ensemble_loss(ensemble, batch, weights)
        loss.backward()
        optimizer.step()
    ensemble.eval()
    with torch.no_grad():
        returns = member_returns(ensemble, batch)[0]
        final = float(bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"], weights[0]))
    return {"loss": final, "seconds": time.perf_counter() - started}
