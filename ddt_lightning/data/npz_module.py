"""Preferences read from one ``.npz`` file, e.g. human labels."""

from __future__ import annotations

from lightning.pytorch.utilities import rank_zero_info

from ddt_lightning.data.base import PreferenceDataModule
from ddt_lightning.data.npz import load_preferences_npz
from ddt_lightning.data.splits import SPLIT_CODES, PreferenceData, check_split_fractions, split_trajectories


class NpzPreferenceDataModule(PreferenceDataModule):
    """Preferences read from one ``.npz`` file (the format in :mod:`ddt_lightning.data.npz`), e.g. human labels.

    Args:
        path: the ``.npz`` file.
        val_fraction: share of trajectories for validation when the file has no ``split`` array.
        test_fraction: share of trajectories for testing when the file has no ``split`` array.
        seed: seed of that random split; pairs whose sides fall in different splits are then dropped.
    """

    def __init__(
        self,
        path: str,
        val_fraction: float = 0.2,
        test_fraction: float = 0.2,
        seed: int = 0,
        batch_size: int = 64,
        eval_batch_size: int = 512,
    ) -> None:
        super().__init__(batch_size=batch_size, eval_batch_size=eval_batch_size)
        self.save_hyperparameters()
        check_split_fractions(val_fraction, test_fraction)
        self.path, self.val_fraction, self.test_fraction, self.seed = path, val_fraction, test_fraction, seed
        self._data()  # read and check the file now, so a bad file fails before any training

    def build(self) -> PreferenceData:
        """Read the file, and split by trajectory unless it says how."""
        trajectories, pairs, split = load_preferences_npz(self.path)
        if split is None:
            split = split_trajectories(trajectories.num_trajectories, self.val_fraction, self.test_fraction, self.seed)
            sides = split[pairs.trajectory]
            within = sides[:, 0] == sides[:, 1]
            # Said once, since a random split can drop most of a small file's pairs and leave a tiny test split.
            counts = ", ".join(f"{name} {int((sides[within, 0] == code).sum())}" for name, code in SPLIT_CODES.items())
            rank_zero_info(f"{self.path}: {int(within.sum())} of {len(pairs)} pairs kept ({counts}); the other "
                           f"{int((~within).sum())} have their sides in different splits of the random trajectory "
                           "split (a `split` array in the file chooses the splits instead).")
            pairs = pairs.select(within)
        return PreferenceData(trajectories, pairs, split)
