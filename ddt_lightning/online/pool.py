"""The loop's trajectories: the data module's own (the first pool and the held-out splits), then each round's new
rollouts, appended to the training split."""

from __future__ import annotations

import torch

from ddt_lightning.data.trajectories import TrajectorySet


def append_trajectories(pool: TrajectorySet, states: torch.Tensor, lengths: torch.Tensor,
                        true_rewards: torch.Tensor) -> TrajectorySet:
    """``pool`` followed by new trajectories (padded ``states [N, T, *S]``); both padded to the longer horizon."""
    horizon = max(pool.horizon, states.shape[1])
    count, new_horizon = states.shape[:2]
    new_index = pool.states.shape[0] + torch.arange(count * new_horizon).reshape(count, new_horizon)

    def pad(index: torch.Tensor) -> torch.Tensor:
        # Padding points at state 0, as TrajectorySet's padding does.
        return torch.nn.functional.pad(index, (0, horizon - index.shape[1]))

    def pad_rewards(rewards: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.pad(rewards, (0, horizon - rewards.shape[1]))

    valid = torch.arange(new_horizon) < lengths[:, None]
    rewards = None
    if pool.true_rewards is not None:
        new_rewards = torch.where(valid, true_rewards.float(), 0.0)
        rewards = torch.cat((pad_rewards(pool.true_rewards), pad_rewards(new_rewards)))
    return TrajectorySet(
        states=torch.cat((pool.states, states.reshape(count * new_horizon, *states.shape[2:]).float())),
        state_index=torch.cat((pad(pool.state_index), pad(new_index))),
        lengths=torch.cat((pool.lengths, lengths.long())),
        true_rewards=rewards,
        feature_names=pool.feature_names,
    )
