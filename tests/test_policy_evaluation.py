"""Evaluation by the true reward: which state each step scores, the out-of-range share, the random floor."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv

from ddt_lightning.data.rewards import CartPoleUprightReward, TrueReward
from ddt_lightning.policy.envs import TrueRewardWrapper, make_true_env
from ddt_lightning.policy.evaluation import (
    Episodes, Evaluation, RandomPolicy, StateBox, evaluate, out_of_range_share, rollout, sb3_policy, score_episodes,
)


class Counter(gym.Env):
    """Observation t after t steps; reward 10 + t for the step taken in state t; truncated after ``limit`` steps."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, limit: int) -> None:
        self.limit, self.t = limit, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        reward = 10.0 + self.t
        self.t += 1
        return np.array([self.t], np.float32), reward, False, self.t >= self.limit, {}


def test_a_state_is_out_of_range_when_any_feature_leaves_the_training_range():
    box = StateBox.of(torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, 0.2]]))
    assert (box.low, box.high) == ((0.0, 0.0), (1.0, 1.0))
    states = torch.tensor([[0.5, 0.5], [1.5, 0.5], [0.5, -0.1], [1.0, 1.0], [2.0, 2.0]])
    # Outside: the second (x), the third (y) and the fifth (both); the range's ends are inside.
    assert out_of_range_share(states, box) == pytest.approx(3 / 5)
    assert out_of_range_share(torch.zeros(0, 2), box) == 0.0


def test_each_step_scores_the_state_it_was_taken_in_and_the_state_after_the_last_step_is_never_scored():
    episodes = rollout([Counter(3), Counter(3)], lambda observations: np.zeros(len(observations), np.int64),
                       seeds=[0, 1], max_steps=5)
    # Three steps from states 0, 1, 2; state 3 (after the last step) is not among them.
    assert episodes.states[:, :, 0].tolist() == [[0, 1, 2, 0, 0]] * 2
    assert episodes.valid.tolist() == [[True, True, True, False, False]] * 2
    scored = score_episodes(episodes, learned=lambda states: states[..., 0] * 2, features=lambda states: states,
                            box=StateBox((0.0,), (1.0,)))
    assert scored.true_returns == (10 + 11 + 12, 10 + 11 + 12)  # the env's rewards
    assert scored.learned_returns == (2 * (0 + 1 + 2),) * 2  # the learned reward of states 0, 1 and 2
    assert scored.out_of_range_share == pytest.approx(1 / 3)  # state 2 of 0, 1, 2


def test_an_env_that_has_ended_is_not_stepped_while_the_others_run_on():
    envs = [Counter(2), Counter(3)]
    episodes = rollout(envs, lambda observations: np.zeros(len(observations), np.int64), seeds=[0, 1], max_steps=5)
    assert episodes.valid.tolist() == [[True, True, False, False, False], [True, True, True, False, False]]
    assert episodes.rewards.sum(1).tolist() == [10 + 11, 10 + 11 + 12]
    assert [env.t for env in envs] == [2, 3]


def test_an_sb3_model_is_asked_for_its_deterministic_action():
    class Model:
        def predict(self, observations, deterministic=False):
            return np.full(len(observations), deterministic), None

    assert sb3_policy(Model())(np.zeros((2, 4))).tolist() == [True, True]


def test_an_evaluation_comes_back_from_its_dict_as_it_was():
    evaluation = Evaluation((1.0, 2.0), (3.0, 4.0), 0.25)
    assert Evaluation.from_dict(evaluation.to_dict()) == evaluation


def test_the_training_box_spans_the_training_split_alone():
    from conftest import tiny_data_settings
    from ddt_lightning.data import GymPreferenceDataModule
    from ddt_lightning.diagnostics.held_out import held_out_data
    from ddt_lightning.policy.evaluation import training_box

    datamodule = GymPreferenceDataModule(**{**tiny_data_settings(), "cache_dir": None})
    data = held_out_data(datamodule)
    flat = data.trajectories.states.flatten(1)
    train = flat[data.train_states]
    box = training_box(datamodule)
    assert box == StateBox(tuple(train.min(0).values.tolist()), tuple(train.max(0).values.tolist()))
    assert box != StateBox.of(flat)  # the held-out states reach further: the test has teeth


class FirstEntry(TrueReward):
    """A labeller reading the first observation entry."""

    def __call__(self, obs: torch.Tensor, env_reward: torch.Tensor) -> torch.Tensor:
        return obs[..., 0]

    def observation_indices(self) -> tuple[int, ...]:
        return (0,)


def test_another_env_pays_its_labeller_of_the_state_acted_in_and_keeps_its_own_reward_in_info():
    env = make_true_env("MountainCar-v0", 4, "standard", FirstEntry())
    assert isinstance(env, TrueRewardWrapper)
    observation, _ = env.reset(seed=3)
    for _ in range(4):
        following, reward, terminated, _, info = env.step(2)
        assert reward == pytest.approx(float(observation[0]))  # the position the action was taken at
        assert info["env_reward"] == -1.0 and not terminated
        observation = following


def test_the_fixed_horizon_cartpole_pays_the_default_labeller_itself_and_wraps_any_other():
    assert not isinstance(make_true_env("CartPole-v1", 10, "standard", None), TrueRewardWrapper)
    assert not isinstance(make_true_env("CartPole-v1", 10, "standard", CartPoleUprightReward()), TrueRewardWrapper)
    env = make_true_env("CartPole-v1", 10, "side", CartPoleUprightReward(x_limit=2.0))
    assert isinstance(env, TrueRewardWrapper)
    observation, _ = next((o, i) for o, i in (env.reset(seed=seed) for seed in range(20)) if o[0] <= 2.4)
    assert 2.0 < observation[0] <= 2.4  # the side start: past the labeller's limit, inside the env's
    _, reward, _, _, info = env.step(0)
    assert reward == 0.0 and info["env_reward"] == 1.0  # outside the labeller's 2.0, inside the env's 2.4


def independent_random_returns(seeds: list[int], policy_seed: int, horizon: int) -> list[float]:
    """The random policy's true returns, by gymnasium's own CartPole stepped past its end and a hand count."""
    envs = [CartPoleEnv() for _ in seeds]
    states = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    space = gym.spaces.Discrete(2)
    space.seed(policy_seed)
    returns = [0.0] * len(seeds)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns about stepping a CartPole after it has terminated
        for _ in range(horizon):
            actions = [int(space.sample()) for _ in seeds]  # one draw per env per step, env by env
            for i, env in enumerate(envs):
                x, _, theta, _ = states[i]
                returns[i] += float(abs(x) <= 2.4 and abs(theta) <= math.radians(12))
                states[i] = env.step(actions[i])[0]
    return returns


def test_the_random_policy_floor_is_its_count_of_in_limit_steps_on_the_fixed_horizon_cartpole():
    seeds, horizon = [100, 101, 102, 103], 200
    make_env = lambda: make_true_env("CartPole-v1", horizon, "standard", None)  # noqa: E731
    env = make_env()
    floor = evaluate(make_env, RandomPolicy(env.action_space, 7), len(seeds), seeds[0], horizon,
                     learned=lambda states: torch.zeros(states.shape[:-1]), features=lambda states: states,
                     box=StateBox((-1e9,) * 4, (1e9,) * 4))
    assert list(floor.true_returns) == independent_random_returns(seeds, 7, horizon)
    # A random cart falls within tens of steps and rarely comes back: far below the 200 of an upright pole.
    assert 0 < floor.true_return_mean < 100


def test_an_episode_set_keeps_only_its_valid_steps_in_the_out_of_range_share():
    states = np.array([[[0.5], [9.0]], [[2.0], [0.5]]], np.float32)
    episodes = Episodes(states, np.ones((2, 2)), np.array([[True, False], [True, True]]))
    scored = score_episodes(episodes, lambda s: s[..., 0], lambda s: s, StateBox((0.0,), (1.0,)))
    # Valid states 0.5, 2.0 and 0.5: one of three is out of range (the invalid 9.0 is not counted).
    assert scored.out_of_range_share == pytest.approx(1 / 3)
    assert scored.true_returns == (1.0, 2.0)
    # The learned reward (the state itself) is summed over the valid steps alone: 0.5, and 2.0 + 0.5.
    assert scored.learned_returns == (0.5, 2.5)



class StricterUpright(CartPoleUprightReward):
    """The default labeller's settings and name, but a stricter rule: it prints exactly as the default does."""

    def __call__(self, obs, env_reward):
        return super().__call__(obs, env_reward) * (obs[..., 0].abs() <= 1.0).float()


StricterUpright.__name__ = "CartPoleUprightReward"  # a user's class of the same name, in another module


def test_a_labeller_that_prints_as_the_default_but_is_another_class_is_scored_by_its_own_rule():
    assert repr(StricterUpright()) == repr(CartPoleUprightReward())
    env = make_true_env("CartPole-v1", 10, "side", StricterUpright())
    assert isinstance(env, TrueRewardWrapper)
    observation, _ = next((o, i) for o, i in (env.reset(seed=seed) for seed in range(20)) if o[0] <= 2.4)
    _, reward, _, _, info = env.step(0)
    assert reward == 0.0 and info["env_reward"] == 1.0  # the side start is past its 1.0, inside the env's 2.4
