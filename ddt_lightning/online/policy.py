"""The loop's policy: SB3 PPO on the current learned reward, continued (not retrained) across rounds.

It trains in the same env as ``ddt-lightning policy`` (the reward's gym env, never terminating, paying the true
reward below the learned-reward wrapper, so SB3's episode statistics are true returns), collects the next round's
trajectories with random actions taken with probability ``exploration``, and is judged by the true reward on
evaluation seeds of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from ddt_lightning.data.rewards import TrueReward
from ddt_lightning.online.config import PolicySettings
from ddt_lightning.online.ensemble import TreeEnsemble
from ddt_lightning.policy.config import build_ppo_arguments
from ddt_lightning.policy.envs import true_env_factory
from ddt_lightning.policy.evaluation import Episodes, Evaluation, RandomPolicy, StateBox, evaluate, rollout, sb3_policy
from ddt_lightning.policy.training import CheckEachStep
from ddt_lightning.reward import LearnedReward, LearnedRewardVecEnvWrapper
from ddt_lightning.reward_nets import RewardNet

# Collection episodes reset with seeds from here on: past the training envs' (0..n_envs) and the evaluation's.
COLLECTION_SEED = 1_000_000


class EnsembleMeanReward(RewardNet):
    """The ensemble members' mean soft reward plus ``std_bonus`` times their standard deviation (imitation's
    mean + alpha * std), as one reward net for the policy.

    Args:
        ensemble: the bootstrap trees (member 0, the round's tree, is left out).
        std_bonus: ``alpha``; 0 is the plain mean.
    """

    def __init__(self, ensemble: TreeEnsemble, std_bonus: float = 0.0) -> None:
        super().__init__(ensemble.input_dim)
        self.ensemble, self.std_bonus = ensemble, std_bonus

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """``mean_k r_k(x) + alpha * std_k r_k(x)`` over members ``1..K``."""
        rewards = self.ensemble(states)[1:]
        mean = rewards.mean(0)
        return mean + self.std_bonus * rewards.std(0, unbiased=False) if self.std_bonus else mean


class ContinuedPPO:
    """PPO whose reward is swapped each round and whose training continues from where the last round stopped.

    Args:
        settings: the config's policy section.
        env_id: the reward's gym env.
        true_reward: the labeller the policy env pays (its evaluation).
        reward: the first learned reward.
        seed: PPO's seed (its training envs reset first with ``seed + i``).
    """

    def __init__(self, settings: PolicySettings, env_id: str, true_reward: TrueReward | None,
                 reward: LearnedReward, seed: int) -> None:
        self.settings, self.seed = settings, seed
        self.make_env = true_env_factory(env_id, settings.horizon, "standard", true_reward)
        venv = VecMonitor(DummyVecEnv([self.make_env] * settings.n_envs))
        self.venv = LearnedRewardVecEnvWrapper(venv, reward)
        self.model = quiet(PPO(env=self.venv, seed=seed, verbose=0, **build_ppo_arguments(settings.ppo)))
        env = self.make_env()
        self.random = RandomPolicy(env.action_space, seed)
        env.close()
        self.rng = np.random.default_rng(seed)

    def learn(self, reward: LearnedReward, timesteps: int, check_interrupt: Callable[[], None] | None = None) -> None:
        """Train ``timesteps`` more env steps on ``reward`` (the wrapper's reward is replaced in place), calling
        ``check_interrupt`` (the loop's deferred Ctrl-C) after every vector step."""
        self.venv.reward = reward
        callback = CheckEachStep(check_interrupt) if check_interrupt is not None else None
        # Continue the rollout counters and schedules of the earlier rounds.
        self.model.learn(total_timesteps=timesteps, reset_num_timesteps=False, callback=callback)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The policy's sampled actions, each replaced by a random one with probability ``exploration``."""
        actions = self.model.predict(observations, deterministic=False)[0]
        explore = self.rng.random(len(observations)) < self.settings.exploration
        if explore.any():
            actions = np.array(actions, copy=True)
            actions[explore] = self.random(observations[explore])
        return actions

    def collect(self, round_index: int) -> Episodes:
        """``settings.trajectories`` episodes of the exploring policy (true rewards per step), seeded by the round."""
        envs = [self.make_env() for _ in range(self.settings.trajectories)]
        first = COLLECTION_SEED + round_index * self.settings.trajectories
        try:
            return rollout(envs, self.act, [first + i for i in range(len(envs))], self.settings.horizon)
        finally:
            for env in envs:
                env.close()

    def evaluate(self, judge: LearnedReward, box: StateBox) -> Evaluation:
        """The deterministic policy's evaluation episodes, scored by the true reward and ``judge``."""
        return evaluate(self.make_env, sb3_policy(self.model), self.settings.eval.episodes, self.settings.eval.seed,
                        self.settings.horizon, judge, judge.features, box)

    def save(self, path: Path) -> None:
        """Write the PPO model (a zip)."""
        self.model.save(path)

    def load(self, path: Path) -> None:
        """Read back a model :meth:`save` wrote, on this env."""
        self.model = quiet(PPO.load(path, env=self.venv))


def quiet(model: PPO) -> PPO:
    """``model`` with a logger that writes nothing: SB3's default one makes a new folder in the temp dir on every
    ``learn`` call, one per round."""
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model

