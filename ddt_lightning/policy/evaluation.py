"""Judging a policy by the true reward: deterministic episodes on seeds of their own, their learned return, and how
many of the states they visit lie outside what the reward was trained on.

Scoring convention (as in the data and the reward wrappers): step ``t`` scores the state ``s_t`` the action was
taken in; the state after the last step is never scored. A high learned return with a low true return, on states
the reward never saw, is reward hacking made visible.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from ddt_lightning.checks import require

# A policy over a batch: observations [E, *obs_shape] -> actions [E, *action_shape].
BatchPolicy = Callable[[np.ndarray], np.ndarray]
# A per-state reward of raw observations [..., *obs_shape] -> [...] (a LearnedReward's soft reading).
ObservationReward = Callable[[torch.Tensor], torch.Tensor]
# Raw observations [..., *obs_shape] -> the reward's features [..., D].
Features = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class StateBox:
    """The per-feature range ``[low, high]`` of the states a reward was trained on (plain lists: it is pickled to
    worker processes and written to JSON)."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    @classmethod
    def of(cls, states: torch.Tensor) -> StateBox:
        """The range of feature states ``[N, D]``."""
        require(states.dim() == 2 and states.shape[0] >= 1, "states", "a non-empty tensor [N, D]",
                tuple(states.shape))
        return cls(tuple(states.min(0).values.tolist()), tuple(states.max(0).values.tolist()))


def out_of_range_share(features: torch.Tensor, box: StateBox) -> float:
    """Share of states ``[N, D]`` with at least one feature outside the box (0.0 for no states)."""
    require(features.dim() == 2 and features.shape[1] == len(box.low), "features",
            f"a tensor [N, {len(box.low)}]", tuple(features.shape))
    if features.shape[0] == 0:
        return 0.0
    low = torch.tensor(box.low, dtype=features.dtype)
    high = torch.tensor(box.high, dtype=features.dtype)
    outside = ((features < low) | (features > high)).any(-1)
    return float(outside.double().mean())


def training_box(datamodule) -> StateBox:
    """The range of the training split's states of a :class:`~ddt_lightning.data.PreferenceDataModule`."""
    from ddt_lightning.diagnostics.held_out import held_out_data

    data = held_out_data(datamodule)
    return StateBox.of(data.trajectories.states[data.train_states].flatten(1))


@dataclass(frozen=True)
class Episodes:
    """Rolled-out episodes: the states acted in ``[E, T, *obs_shape]``, the env's rewards ``[E, T]`` and the valid
    steps ``[E, T]`` (all ``True`` for a fixed-horizon env)."""

    states: np.ndarray
    rewards: np.ndarray
    valid: np.ndarray


def rollout(envs: Sequence[gym.Env], policy: BatchPolicy, seeds: Sequence[int], max_steps: int) -> Episodes:
    """Run one episode in each env (env ``i`` reset with ``seeds[i]``), all envs stepped together by one batched
    policy call per step, for at most ``max_steps`` steps."""
    require(len(envs) == len(seeds) >= 1, "seeds", f"one per env ({len(envs)})", list(seeds))
    observations = [env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds)]
    shape = np.asarray(observations[0]).shape
    states = np.zeros((len(envs), max_steps, *shape), dtype=np.float32)
    rewards = np.zeros((len(envs), max_steps), dtype=np.float64)
    valid = np.zeros((len(envs), max_steps), dtype=bool)
    running = np.ones(len(envs), dtype=bool)
    for t in range(max_steps):
        if not running.any():
            break
        batch = np.stack([np.asarray(obs, dtype=np.float32) for obs in observations])
        actions = policy(batch)
        for i, env in enumerate(envs):
            if not running[i]:
                continue
            states[i, t], valid[i, t] = batch[i], True
            action = actions[i].item() if isinstance(env.action_space, gym.spaces.Discrete) else actions[i]
            observations[i], reward, terminated, truncated, _ = env.step(action)
            rewards[i, t] = float(reward)
            running[i] = not (terminated or truncated)
    return Episodes(states, rewards, valid)


class RandomPolicy:
    """Uniformly random actions from a copy of ``action_space`` seeded with ``seed``: the floor of the table."""

    def __init__(self, action_space: gym.Space, seed: int) -> None:
        self.space = copy.deepcopy(action_space)
        self.space.seed(int(seed))

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """One sampled action per observation."""
        return np.stack([np.asarray(self.space.sample()) for _ in range(len(observations))])


def sb3_policy(model) -> BatchPolicy:
    """An SB3 model's deterministic action for each observation of a batch."""
    return lambda observations: model.predict(observations, deterministic=True)[0]


@dataclass(frozen=True)
class Evaluation:
    """Per episode: the true return and the learned return; over all visited states: the out-of-range share."""

    true_returns: tuple[float, ...]
    learned_returns: tuple[float, ...]
    out_of_range_share: float

    @property
    def true_return_mean(self) -> float:
        """Mean true return over the episodes."""
        return float(np.mean(self.true_returns))

    @property
    def learned_return_mean(self) -> float:
        """Mean learned return over the same episodes."""
        return float(np.mean(self.learned_returns))

    def metrics(self, prefix: str = "eval/") -> dict[str, float]:
        """The means, the true return's standard deviation and the out-of-range share as flat metrics."""
        return {f"{prefix}true_return_mean": self.true_return_mean,
                f"{prefix}true_return_std": float(np.std(self.true_returns)),
                f"{prefix}learned_return_mean": self.learned_return_mean,
                f"{prefix}out_of_range_share": self.out_of_range_share}

    def to_dict(self) -> dict:
        """The numbers as JSON values."""
        return {"true_return_mean": self.true_return_mean, "learned_return_mean": self.learned_return_mean,
                "out_of_range_share": self.out_of_range_share, "true_returns": list(self.true_returns),
                "learned_returns": list(self.learned_returns)}

    @classmethod
    def from_dict(cls, values: dict) -> Evaluation:
        """Back from :meth:`to_dict`."""
        return cls(tuple(values["true_returns"]), tuple(values["learned_returns"]), values["out_of_range_share"])


@torch.no_grad()
def score_episodes(episodes: Episodes, learned: ObservationReward, features: Features, box: StateBox) -> Evaluation:
    """True returns (the env's rewards), learned returns and the out-of-range share of the episodes' states."""
    states = torch.from_numpy(episodes.states)
    valid = torch.from_numpy(episodes.valid)
    learned_rewards = learned(states).double() * valid
    visited = features(states)[valid]
    return Evaluation(true_returns=tuple((episodes.rewards * episodes.valid).sum(1).tolist()),
                      learned_returns=tuple(learned_rewards.sum(1).tolist()),
                      out_of_range_share=out_of_range_share(visited.flatten(1), box))


def evaluate(make_env: Callable[[], gym.Env], policy: BatchPolicy, episodes: int, seed: int, max_steps: int,
             learned: ObservationReward, features: Features, box: StateBox) -> Evaluation:
    """Score ``episodes`` episodes of ``policy``, episode ``i`` reset with ``seed + i``, in envs whose reward is the
    true one."""
    envs = [make_env() for _ in range(episodes)]
    try:
        rolled = rollout(envs, policy, [seed + i for i in range(episodes)], max_steps)
    finally:
        for env in envs:
            env.close()
    return score_episodes(rolled, learned, features, box)
