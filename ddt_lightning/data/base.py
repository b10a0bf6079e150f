"""The base LightningDataModule: a subclass builds the data; this class splits, batches and exports it."""

from __future__ import annotations

import inspect
from pathlib import Path
from types import FrameType
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch
from torch.utils.data import DataLoader

from ddt_lightning.checks import require, require_int_at_least
from ddt_lightning.config_files import class_path_of
from ddt_lightning.data.batches import PairBatches, TrajectoryBatches, eval_loader, move_batch, train_loader
from ddt_lightning.data.npz import save_preferences_npz
from ddt_lightning.data.rewards import TrueReward
from ddt_lightning.data.splits import PreferenceData
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet


class PreferenceDataModule(pl.LightningDataModule):
    """Base class: subclasses implement :meth:`build`; this class splits, batches and exports.

    Under a distributed Trainer (e.g. DDP) every loader serves this process's share of its split,
    with no item repeated across processes (see :mod:`ddt_lightning.data.batches`).

    Args:
        batch_size: preference pairs per training batch (per process).
        eval_batch_size: pairs or trajectories per validation/test/predict batch (at most, per process).
    """

    def __init__(self, batch_size: int = 64, eval_batch_size: int = 512) -> None:
        super().__init__()
        require_int_at_least(batch_size, "batch_size", 1)
        require_int_at_least(eval_batch_size, "eval_batch_size", 1)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self._built: PreferenceData | None = None

    def save_hyperparameters(self, *args: Any, ignore: Any = None, frame: FrameType | None = None,
                             logger: bool = True) -> None:
        """Lightning's, with the settings kept as LightningCLI keeps them: the class as ``_class_path`` and a
        labeller as its ``{class_path, init_args}``, so a checkpoint made from Python loads ``weights_only`` and
        rebuilds its data as a CLI one does."""
        super().save_hyperparameters(*args, ignore=ignore, frame=frame or inspect.currentframe().f_back,
                                     logger=logger)
        self.hparams.setdefault("_class_path", class_path_of(type(self)))
        for key, value in self.hparams.items():
            if isinstance(value, TrueReward):
                self.hparams[key] = value.class_config()

    def build(self) -> PreferenceData:
        """Build all trajectories, all labelled pairs, and each trajectory's split."""
        raise NotImplementedError

    @property
    def data(self) -> PreferenceData:
        """Everything :meth:`build` made (built on first use, then kept)."""
        return self._data()

    def _data(self) -> PreferenceData:
        if self._built is None:
            self._built = self.build()
        return self._built

    @property
    def trajectories(self) -> TrajectorySet:
        """All trajectories of every split."""
        return self.data.trajectories

    @property
    def pairs(self) -> PreferencePairs:
        """All labelled pairs of every split."""
        return self.data.pairs

    @property
    def trajectory_split(self) -> torch.Tensor:
        """Split code of each trajectory: 0 train, 1 val, 2 test."""
        return self.data.split

    @property
    def input_dim(self) -> int:
        """Number of features of one flattened state, for the model."""
        return self.trajectories.input_dim

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Name of each input feature."""
        names = self.trajectories.feature_names
        return names or tuple(f"x{i}" for i in range(self.input_dim))

    @property
    def state_labels(self) -> torch.Tensor | None:
        """A class label per state ``[S]`` (e.g. the digit of an image) for per-class diagnostics, or ``None``."""
        return None

    @property
    def observation_shape(self) -> tuple[int, ...] | None:
        """Shape of one raw observation of the env the data were made in, or ``None`` when they come from no env."""
        return None

    def observation_features(self, observations: torch.Tensor | np.ndarray) -> torch.Tensor:
        """What the reward net sees of raw env observations: ``[..., *observation_shape] -> [..., input_dim]`` float32.

        Exactly what the data did to the env's observations before storing them as states; a subclass whose data
        come from an env overrides it.

        Raises:
            ConfigError: here, for data made in no env (read from a ``.npz`` file, say): no observation maps to them.
        """
        require(False, "the reward's data", "made in an env (such as GymPreferenceDataModule's or "
                "MNISTPreferenceDataModule's) to turn env observations into its features", type(self).__name__)

    def _env_observations(self, observations: torch.Tensor | np.ndarray) -> torch.Tensor:
        """``observations`` as a tensor, checked to end in :attr:`observation_shape`."""
        # A tensor stays as it is: a trace (the export) would record as_tensor's result as a constant.
        if not isinstance(observations, torch.Tensor):
            observations = torch.as_tensor(observations)
        shape = self.observation_shape
        require(tuple(observations.shape[observations.dim() - len(shape):]) == shape, "observations",
                f"of shape [..., {', '.join(str(size) for size in shape)}] (the observations of the env the data "
                "were made in)", tuple(observations.shape))
        return observations

    def true_state_reward(self, states: torch.Tensor) -> torch.Tensor | None:
        """The true reward of any states ``[..., *state_shape] -> [...]``, or ``None`` when it is not a function of them."""
        return None

    def split_pairs(self, name: str) -> PreferencePairs:
        """The pairs of one split (``"train"``, ``"val"`` or ``"test"``)."""
        return self.data.split_pairs(name)

    def split_trajectory_ids(self, name: str) -> torch.Tensor:
        """Indices of the trajectories of one split."""
        return self.data.split_trajectory_ids(name)

    def setup(self, stage: str) -> None:
        """Build (or load from cache) the data once; every stage shares it."""
        self._data()

    def train_dataloader(self) -> DataLoader:
        """Shuffled batches of this process's share of the training pairs, in an order fixed by the seed and epoch."""
        pairs = PairBatches(self.trajectories, self.split_pairs("train"))
        num_processes, rank = self._processes()
        require(len(pairs) >= num_processes, "the number of training pairs",
                f">= the number of processes ({num_processes})", len(pairs))
        seed = torch.initial_seed()
        if self.trainer is not None:
            # Every process must shuffle alike, or pairs would be skipped and repeated across processes.
            seed = self.trainer.strategy.broadcast(seed)
        return train_loader(pairs, self.batch_size, seed, num_processes, rank)

    def val_dataloader(self) -> DataLoader:
        """Validation pairs, then validation trajectories when the true reward is known."""
        return self._eval_loader("val")

    def test_dataloader(self) -> DataLoader:
        """Test pairs, then test trajectories when the true reward is known."""
        return self._eval_loader("test")

    def predict_dataloader(self) -> DataLoader:
        """Whole test trajectories, for per-step reward predictions."""
        num_processes, rank = self._processes()
        trajectories = TrajectoryBatches(self.trajectories, self.split_trajectory_ids("test"))
        return eval_loader([trajectories], self.eval_batch_size, num_processes, rank)

    def _eval_loader(self, name: str) -> DataLoader:
        # One loader, so Lightning reports each metric once: pair batches score preferences, and trajectory
        # batches (the keys differ: "labels" against "true_returns") score returns.
        parts = [PairBatches(self.trajectories, self.split_pairs(name))]
        if self.trajectories.true_rewards is not None:
            parts.append(TrajectoryBatches(self.trajectories, self.split_trajectory_ids(name)))
        num_processes, rank = self._processes()
        return eval_loader(parts, self.eval_batch_size, num_processes, rank)

    def _processes(self) -> tuple[int, int]:
        # The Trainer's world size and this process's global rank; one process outside a Trainer.
        if self.trainer is None:
            return 1, 0
        return self.trainer.world_size, self.trainer.global_rank

    def transfer_batch_to_device(
        self, batch: dict[str, torch.Tensor], device: torch.device, dataloader_idx: int
    ) -> dict[str, torch.Tensor]:
        """Move one of this module's batches (always a flat dict of tensors) to ``device``."""
        # Lightning's default walks any collection generically: ~2% of a CartPole step for 3 tensors.
        return move_batch(batch, device)

    def save_npz(self, path: str | Path) -> None:
        """Export every split's trajectories, pairs and labels in the documented ``.npz`` format."""
        save_preferences_npz(path, self.trajectories, self.pairs, self.trajectory_split)
