"""What the diagnostics read from a datamodule: its trajectories and the ids of each split's states and pairs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet


@dataclass(frozen=True)
class HeldOutData:
    """The trajectories of every split, and the ids of the training and held-out (test) parts.

    Attributes:
        trajectories: every trajectory of every split.
        train_states: ids ``[Ntr]`` of the training states (valid steps).
        test_states: ids ``[Nte]`` of the held-out (test) states.
        test_trajectories: ids of the test trajectories.
        test_pairs: the test preference pairs.
        transitions: ``[M, 2]`` state ids of consecutive held-out steps ``(s_t, s_t+1)``.
        state_true_reward: the stored true reward of each state ``[S]`` (``None`` when unknown).
        feature_names: one name per flattened input feature.
    """

    trajectories: TrajectorySet
    train_states: torch.Tensor
    test_states: torch.Tensor
    test_trajectories: torch.Tensor
    test_pairs: PreferencePairs
    transitions: torch.Tensor
    state_true_reward: torch.Tensor | None
    feature_names: tuple[str, ...]


def _valid_state_ids(trajectories: TrajectorySet, trajectory_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """State ids of the valid steps of some trajectories, and ids of their consecutive-step transitions ``[M, 2]``."""
    index = trajectories.state_index[trajectory_ids]
    steps = torch.arange(trajectories.horizon)
    valid = steps < trajectories.lengths[trajectory_ids, None]
    has_next = steps[:-1] < (trajectories.lengths[trajectory_ids, None] - 1)
    transitions = torch.stack((index[:, :-1][has_next], index[:, 1:][has_next]), dim=-1)
    return index[valid], transitions


def held_out_data(datamodule: Any) -> HeldOutData:
    """Collect the training and test parts of a :class:`~ddt_lightning.data.PreferenceDataModule`."""
    trajectories = datamodule.trajectories
    train_states, _ = _valid_state_ids(trajectories, datamodule.split_trajectory_ids("train"))
    test_ids = datamodule.split_trajectory_ids("test")
    test_states, transitions = _valid_state_ids(trajectories, test_ids)
    state_true_reward = None
    if trajectories.true_rewards is not None:
        valid = torch.arange(trajectories.horizon) < trajectories.lengths[:, None]
        state_true_reward = torch.zeros(trajectories.states.shape[0])
        state_true_reward[trajectories.state_index[valid]] = trajectories.true_rewards[valid].float()
    return HeldOutData(trajectories, train_states, test_states, test_ids, datamodule.split_pairs("test"),
                       transitions, state_true_reward, tuple(datamodule.feature_names))
