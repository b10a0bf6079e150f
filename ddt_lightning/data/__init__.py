"""Data: environments -> trajectories -> snippet pairs -> batches."""

from ddt_lightning.data.datamodules import GymPreferenceDataModule, NpzPreferenceDataModule, PreferenceDataModule
from ddt_lightning.data.mnist import MNISTPreferenceDataModule
from ddt_lightning.data.npz import load_preferences_npz, save_preferences_npz
from ddt_lightning.data.pairs import label_preferences, sample_preference_pairs
from ddt_lightning.data.rewards import CartPoleUprightReward, EnvReward, TrueReward
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet

__all__ = [
    "CartPoleUprightReward",
    "EnvReward",
    "GymPreferenceDataModule",
    "MNISTPreferenceDataModule",
    "NpzPreferenceDataModule",
    "PreferenceDataModule",
    "PreferencePairs",
    "TrajectorySet",
    "TrueReward",
    "label_preferences",
    "load_preferences_npz",
    "sample_preference_pairs",
    "save_preferences_npz",
]
