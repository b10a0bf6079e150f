"""The LightningModule: a :class:`SoftDecisionTree` reward trained with the Bradley-Terry loss."""

from __future__ import annotations

import math
from collections.abc import Sequence

import lightning.pytorch as pl
import torch

from ddt_lightning.checks import require
from ddt_lightning.metrics import spearman
from ddt_lightning.preference import bradley_terry_loss, preference_scores, snippet_returns
from ddt_lightning.tree import SoftDecisionTree

# Attributes reassigned on every training step that only ever hold a str, an int or None. Lightning sets
# _current_fx_name around each of the ~16 hook calls of a step; through nn.Module.__setattr__ and its
# parameter/module/buffer checks that cost ~6% of a CartPole step (README, Performance).
_PLAIN_ATTRIBUTES = frozenset({"_current_fx_name", "_train_loss_count"})


class DDTRewardModel(pl.LightningModule):
    """Learn a tree-shaped reward from pairwise preferences.

    Args:
        input_dim: features per flattened state; linked from the datamodule by the CLI.
        depth: tree depth (``2^depth`` leaves).
        num_classes: number of reward classes.
        reward_range: ``[r_min, r_max]`` over which the class values are evenly spaced.
        reward_values: explicit class values (overrides ``num_classes`` and ``reward_range``).
        beta: routing inverse temperature (its initial value when ``learn_beta``).
        learn_beta: learn ``beta`` (kept positive) instead of fixing it.
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        balance_penalty: weight ``lambda`` of the Frosst & Hinton balance penalty; 0 turns it off.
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
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        balance_penalty: float = 0.0,
    ) -> None:
        super().__init__()
        require(isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0, "lr", "a finite number > 0", lr)
        require(isinstance(weight_decay, (int, float)) and weight_decay >= 0, "weight_decay", "a number >= 0",
                weight_decay)
        require(isinstance(balance_penalty, (int, float)) and balance_penalty >= 0, "balance_penalty",
                "a number >= 0", balance_penalty)
        self.save_hyperparameters()
        self.tree = SoftDecisionTree(
            input_dim, depth, num_classes, tuple(reward_range), reward_values, beta, learn_beta
        )
        self._epoch_sums: dict[str, dict[str, list[torch.Tensor]]] = {}
        self._train_loss_sum, self._train_loss_count = torch.zeros(()), 0
        # One zero_grad/backward/step per batch, written out: Lightning's automatic-optimization closure and
        # its hooks cost ~8% of this tiny model's step (README, Performance). The Trainer's gradient_clip_val
        # and accumulate_grad_batches cannot apply then: the CLI refuses them, a bare Trainer raises.
        self.automatic_optimization = False

    def __setattr__(self, name: str, value: object) -> None:
        """Set ``name``; the per-step bookkeeping attributes skip nn.Module's registration checks."""
        if name in _PLAIN_ATTRIBUTES:
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def forward(self, states: torch.Tensor, lead_dims: int, hard: bool = False) -> torch.Tensor:
        """Per-state reward of ``states [*lead, *state_shape]`` with ``lead_dims`` leading dims: ``-> [*lead]``."""
        flat = states.flatten(start_dim=lead_dims)
        return self.tree.hard_reward(flat) if hard else self.tree(flat)

    def pair_returns(self, batch: dict[str, torch.Tensor], hard: bool = False) -> torch.Tensor:
        """Predicted snippet returns ``[B, 2]`` of a pair batch."""
        return snippet_returns(self(batch["states"], lead_dims=3, hard=hard), batch["mask"])

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        """One Adam step on the Bradley-Terry loss (plus the optional balance penalty) of a batch of pairs."""
        returns = self.pair_returns(batch)
        loss = bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"])
        if self.hparams.balance_penalty > 0:
            states = batch["states"].flatten(start_dim=3)[batch["mask"]]
            loss = loss + self.hparams.balance_penalty * self.tree.balance_penalty(states)
        # Accumulate on the device and log once per epoch: a per-step self.log costs more than the
        # tiny model's whole step (see the README's Performance section).
        batch_size = returns.shape[0]
        self._train_loss_sum.add_(loss.detach() * batch_size)  # in place: no Module.__setattr__ per step
        self._train_loss_count += batch_size
        optimizer = self.optimizers()
        optimizer.zero_grad(set_to_none=True)
        self.manual_backward(loss)
        optimizer.step()
        return loss

    def on_train_epoch_start(self) -> None:
        """Reset the epoch's running training-loss sum."""
        self._train_loss_sum, self._train_loss_count = torch.zeros((), device=self.device), 0

    def on_train_epoch_end(self) -> None:
        """Log ``train/loss``, the pair-weighted mean over the epoch's batches."""
        if self._train_loss_count:
            self.log("train/loss", self._train_loss_sum / self._train_loss_count)

    def _eval_step(self, batch: dict[str, torch.Tensor], stage: str) -> None:
        # Sums, not means: _eval_epoch_end adds them up over batches and then over processes.
        if batch["mask"].shape[0] == 0:
            return  # this process's share ran out before the others' (see ddt_lightning.data.batches)
        sums = self._epoch_sums.setdefault(stage, {})
        if "labels" in batch:
            labels = batch["labels"]
            returns = self.pair_returns(batch)
            loss = bradley_terry_loss(returns[:, 0], returns[:, 1], labels)
            pair_sums = [loss * labels.shape[0], returns.new_tensor(labels.shape[0]),
                         *preference_scores(returns[:, 0], returns[:, 1], labels)]
            if self.tree.has_hard_reward:
                hard_returns = self.pair_returns(batch, hard=True)
                pair_sums += preference_scores(hard_returns[:, 0], hard_returns[:, 1], labels)
            sums["pairs"] = sums.get("pairs", 0) + torch.stack(pair_sums)
        else:
            predicted = snippet_returns(self(batch["states"], lead_dims=2), batch["mask"])
            sums.setdefault("returns", []).append(torch.stack((predicted, batch["true_returns"]), dim=1))

    def _eval_epoch_end(self, stage: str) -> None:
        # Every process joins each collective below, also one that saw no batch of a kind, or the others would wait.
        sums = self._epoch_sums.pop(stage, {})
        num_sums = 6 if self.tree.has_hard_reward else 4
        pair_sums = sums.get("pairs", torch.zeros(num_sums, device=self.device))
        loss_sum, num_pairs, correct, decided, *hard = self.trainer.strategy.reduce(pair_sums, reduce_op="sum")
        if num_pairs > 0:
            self._log_synced(f"{stage}/loss", loss_sum / num_pairs)
            self._log_synced(f"{stage}/pref_acc", correct / decided)
            if hard:
                self._log_synced(f"{stage}/pref_acc_hard", hard[0] / hard[1])
        returns = torch.cat(sums.get("returns", [torch.zeros(0, 2, device=self.device)]))
        returns = self._gather_processes(returns)
        if returns.shape[0] > 0:
            self._log_synced(f"{stage}/return_spearman", spearman(returns[:, 0], returns[:, 1]))

    def _log_synced(self, name: str, value: torch.Tensor | float) -> None:
        # Every process already holds the same all-process value: the max over processes keeps it exactly (a mean
        # of copies could round), and sync_dist tells Lightning that the epoch metric is synced.
        self.log(name, value, sync_dist=True, reduce_fx="max")

    def _gather_processes(self, values: torch.Tensor) -> torch.Tensor:
        # Every process's values [n_p, ...] concatenated in rank order; processes may hold different n_p.
        world_size = self.trainer.world_size
        if world_size == 1:
            return values
        # torch.distributed directly: LightningModule.all_gather goes through a deprecated autograd-aware gather.
        # all_gather needs one shape on every process: pad to the longest share, then cut each back to its length.
        lengths = [torch.zeros((), dtype=torch.long, device=values.device) for _ in range(world_size)]
        torch.distributed.all_gather(lengths, torch.tensor(values.shape[0], device=values.device))
        padded = values.new_zeros(int(max(lengths)), *values.shape[1:])
        padded[: values.shape[0]] = values
        parts = [torch.empty_like(padded) for _ in range(world_size)]
        torch.distributed.all_gather(parts, padded)
        return torch.cat([part[: int(length)] for part, length in zip(parts, lengths)])

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """Accumulate validation loss, soft/hard preference accuracy and trajectory returns."""
        self._eval_step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        """Log ``val/loss``, ``val/pref_acc``, ``val/pref_acc_hard`` and ``val/return_spearman``, over all processes."""
        self._eval_epoch_end("val")

    def test_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        """Accumulate the same quantities on the test split."""
        self._eval_step(batch, "test")

    def on_test_epoch_end(self) -> None:
        """Log the ``test/*`` metrics, over all processes."""
        self._eval_epoch_end("test")

    def predict_step(self, batch: dict[str, torch.Tensor], batch_idx: int, dataloader_idx: int = 0) -> dict:
        """Per-step soft and hard rewards ``[B, T]`` (zero on padding) of a trajectory batch."""
        mask = batch["mask"]
        return {
            "soft_reward": self(batch["states"], lead_dims=2) * mask,
            "hard_reward": self(batch["states"], lead_dims=2, hard=True) * mask,
            "mask": mask,
        }

    def configure_optimizers(self) -> torch.optim.Optimizer:
        """Adam with the configured learning rate and weight decay."""
        # fused: one kernel per step instead of a dozen small ops per parameter (same update rule).
        return torch.optim.Adam(
            self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay, fused=True
        )
