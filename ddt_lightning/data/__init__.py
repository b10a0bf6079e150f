"""Data: environments -> trajectories -> snippet pairs -> batches."""

from ddt_lightning.data.base import PreferenceDataModule
from ddt_lightning.data.gym import GymPreferenceDataModule
from ddt_lightning.data.mnist import MNISTPreferenceDataModule
from ddt_lightning.data.npz import load_preferences_npz, save_preferences_npz
from ddt_lightning.data.npz_module import NpzPreferenceDataModule
from ddt_lightning.data.pairs import label_preferences, sample_preference_pairs
from ddt_lightning.data.rewards import CartPoleUprightReward, EnvReward, TrueReward
from ddt_lightning.data.splits import SPLIT_CODES, PreferenceData, sample_pairs_per_split, split_trajectories
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

__all__ = [
    "SPLIT_CODES",
    "CartPoleUprightReward",
    "EnvReward",
    "GymPreferenceDataModule",
    "MNISTPreferenceDataModule",
    "NpzPreferenceDataModule",
    "PreferenceData",
    "PreferenceDataModule",
    "PreferencePairs",
    "TrajectorySet",
    "TrueReward",
    "label_preferences",
    "load_preferences_npz",
    "sample_pairs_per_split",
    "sample_preference_pairs",
    "save_preferences_npz",
    "split_trajectories",
]
