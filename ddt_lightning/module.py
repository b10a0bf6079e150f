"""The LightningModule: a :class:`~ddt_lightning.reward_nets.RewardNet` trained on pairwise preferences."""

from __future__ import annotations

import lightning.pytorch as pl
import torch

from ddt_lightning import preference
from ddt_lightning.checks import require, require_non_negative, require_positive
from ddt_lightning.memory import require_memory
from ddt_lightning.metrics import spearman
from ddt_lightning.preference import (
    bradley_terry_loss,
    preference_loss,
    preference_scores,
    require_tree_for_balance_penalty,
    snippet_returns,
)
from ddt_lightning.reward_nets import RewardNet, reward_net_config

_FLOAT_BYTES = 4
# Adam keeps two moments per parameter, and backward one gradient: three more copies of the parameters.
_OPTIMIZER_COPIES = 3


class DDTRewardModel(pl.LightningModule):
    """Learn a per-state reward network (a :class:`~ddt_lightning.tree.SoftDecisionTree` or another) from preferences.

    Hyperparameters are plain values, the same whether ``LightningCLI`` or Python built the module: ``lr``,
    ``weight_decay``, ``balance_penalty``, and ``reward_net`` as the network's
    ``{"class_path", "init_args"}`` (:func:`~ddt_lightning.reward_nets.reward_net_config`), never the network
    itself. Checkpoints therefore load with ``torch.load(weights_only=True)``, and
    :func:`~ddt_lightning.checkpoints.reward_net_from_checkpoint` rebuilds the trained network from one; the
    whole module is ``DDTRewardModel.load_from_checkpoint(path, reward_net=that_network)``.

    Args:
        reward_net: the network to train (config ``model.reward_net: {class_path, init_args}``; the CLI links
            the data's ``input_dim`` into its ``init_args``).
        lr: Adam learning rate.
        weight_decay: Adam weight decay.
        balance_penalty: weight ``lambda`` of the Frosst & Hinton balance penalty (a tree's); 0 turns it off.

    Raises:
        ConfigError: for a setting out of range, or ``balance_penalty > 0`` with a network that is not a tree.
    """

    def __init__(
        self,
        reward_net: RewardNet,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        balance_penalty: float = 0.0,
    ) -> None:
        super().__init__()
        require(isinstance(reward_net, RewardNet), "reward_net", "a RewardNet (such as ddt_lightning.SoftDecisionTree)",
                type(reward_net).__name__)
        require_positive(lr, "lr")
        require_non_negative(weight_decay, "weight_decay")
        require_non_negative(balance_penalty, "balance_penalty")
        require_tree_for_balance_penalty(reward_net, balance_penalty)
        self.save_hyperparameters({
            "reward_net": reward_net_config(reward_net), "lr": lr, "weight_decay": weight_decay,
            "balance_penalty": balance_penalty,
        })
        self.reward_net = reward_net
        self._epoch_sums: dict[str, dict[str, list[torch.Tensor]]] = {}
        self._train_loss_sum, self._train_loss_count = torch.zeros(()), 0

    def setup(self, stage: str) -> None:
        """Fail in one line, before any batch runs, when this stage's tensors would not fit in memory.

        The estimate is by purpose: on a device other than the CPU the parameters (on the CPU they are allocated
        already), in ``fit`` their gradients and Adam state and the activations of the largest training batch,
        and always those of the largest eval batch (both batches counted, to err on the safe side).
        """
        device = self.trainer.strategy.root_device
        net = self.reward_net
        arguments = ", ".join(f"{name}={value!r}" for name, value in net.init_args.items())
        require_memory(self._memory_needed(stage, device), "reward_net",
                       "training it" if stage == "fit" else f"running {stage} on it",
                       f"{type(net).__name__}({arguments})", device)

    def _memory_needed(self, stage: str, device: torch.device) -> dict[str, int]:
        # Bytes by purpose, beyond what is allocated on the device already.
        net = self.reward_net
        needed: dict[str, int] = {}
        if device.type != "cpu":
            needed["parameters"] = sum(t.numel() * t.element_size() for t in (*net.parameters(), *net.buffers()))
        if stage == "fit":
            parameter_bytes = sum(p.numel() * p.element_size() for p in net.parameters() if p.requires_grad)
            needed["gradients and Adam state"] = _OPTIMIZER_COPIES * parameter_bytes
        states = _states_per_batch(self.trainer.datamodule)
        if states is None:
            return needed
        train_states, eval_states = states
        if stage == "fit":
            activations = net.activation_bytes(train_states, training=True)
            if self.hparams.balance_penalty > 0:
                activations += net.balance_penalty_bytes(train_states)
            needed[f"a training batch of {train_states:,} states"] = (
                activations + _FLOAT_BYTES * train_states * net.input_dim)
        needed[f"an eval batch of {eval_states:,} states (data.eval_batch_size)"] = (
            net.activation_bytes(eval_states, training=False) + _FLOAT_BYTES * eval_states * net.input_dim)
        return needed

    def forward(self, states: torch.Tensor, lead_dims: int, hard: bool = False) -> torch.Tensor:
        """Per-state reward of ``states [*lead, *state_shape]`` with ``lead_dims`` leading dims: ``-> [*lead]``.

        ``hard`` gives the network's hard reward (only where ``reward_net.has_hard_reward``).
        """
        flat = states.flatten(start_dim=lead_dims)
        return self.reward_net.hard_reward(flat) if hard else self.reward_net(flat)

    def pair_returns(self, batch: dict[str, torch.Tensor], hard: bool = False) -> torch.Tensor:
        """Predicted snippet returns ``[B, 2]`` of a pair batch."""
        return preference.pair_returns(self.reward_net, batch, hard)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        """The batch's training loss (:func:`~ddt_lightning.preference.preference_loss`), for Lightning to step on."""
        loss = preference_loss(self.reward_net, batch, self.hparams.balance_penalty)
        # Accumulate on the device and log once per epoch: a per-step self.log costs more than the
        # tiny model's whole step.
        batch_size = batch["labels"].shape[0]
        self._train_loss_sum.add_(loss.detach() * batch_size)
        self._train_loss_count += batch_size
        return loss

    def on_train_epoch_start(self) -> None:
        """Reset the epoch's running training-loss sum."""
        self._train_loss_sum, self._train_loss_count = torch.zeros((), device=self.device), 0

    def on_train_epoch_end(self) -> None:
        """Log ``train/loss``, the pair-weighted mean over the epoch's batches of every process."""
        sums = torch.stack((self._train_loss_sum, self._train_loss_sum.new_tensor(self._train_loss_count)))
        loss_sum, num_pairs = self.trainer.strategy.reduce(sums, reduce_op="sum")
        if num_pairs > 0:
            self._log_synced("train/loss", loss_sum / num_pairs)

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
            if self.reward_net.has_hard_reward:
                hard_returns = self.pair_returns(batch, hard=True)
                pair_sums += preference_scores(hard_returns[:, 0], hard_returns[:, 1], labels)
            sums["pairs"] = sums.get("pairs", 0) + torch.stack(pair_sums)
        else:
            predicted = snippet_returns(self(batch["states"], lead_dims=2), batch["mask"])
            sums.setdefault("returns", []).append(torch.stack((predicted, batch["true_returns"]), dim=1))

    def _eval_epoch_end(self, stage: str) -> None:
        # Every process joins each collective below, also one that saw no batch of a kind, or the others would wait.
        sums = self._epoch_sums.pop(stage, {})
        num_sums = 6 if self.reward_net.has_hard_reward else 4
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
        """Per-step ``soft_reward`` and (where the network has one) ``hard_reward`` ``[B, T]``, zero on padding."""
        mask = batch["mask"]
        rewards = {"soft_reward": self(batch["states"], lead_dims=2) * mask}
        if self.reward_net.has_hard_reward:
            rewards["hard_reward"] = self(batch["states"], lead_dims=2, hard=True) * mask
        return {**rewards, "mask": mask}

    def configure_optimizers(self) -> torch.optim.Optimizer:
        """Adam with the configured learning rate and weight decay."""
        # fused: one kernel per step instead of a dozen small ops per parameter (same update rule).
        return torch.optim.Adam(
            self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay, fused=True
        )


def _states_per_batch(datamodule: pl.LightningDataModule | None) -> tuple[int, int] | None:
    """States in the largest training batch and the largest eval batch of a preference datamodule, else ``None``."""
    from ddt_lightning.data import PreferenceDataModule  # the data package is heavy; only setup needs it

    if not isinstance(datamodule, PreferenceDataModule):
        return None
    # A pair batch holds both snippets, padded to the longest; a trajectory batch pads to the horizon.
    train_pairs = datamodule.split_pairs("train")
    train_states = min(datamodule.batch_size, len(train_pairs)) * 2 * train_pairs.max_length
    eval_states = datamodule.eval_batch_size * max(2 * datamodule.pairs.max_length, datamodule.trajectories.horizon)
    return train_states, eval_states
