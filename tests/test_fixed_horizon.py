"""The policy envs: a fixed-horizon CartPole scored by the paper's labeller, and other envs that never terminate."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from ddt_lightning.checks import ConfigError
from ddt_lightning.data import CartPoleUprightReward
from ddt_lightning.envs import FIXED_HORIZON_CARTPOLE_ID, FixedHorizonCartPole, has_side_start, policy_env


def hand_count(states: np.ndarray) -> np.ndarray:
    """1 where |x| <= 2.4 and |theta| <= 12 degrees, written out here apart from the package's rule."""
    return ((np.abs(states[:, 0]) <= 2.4) & (np.abs(states[:, 2]) <= 12 * math.pi / 180)).astype(np.float64)


def roll(env: gym.Env, actions: list[int]) -> tuple[np.ndarray, np.ndarray, list[bool], list[bool]]:
    """States acted in ``[T, 4]``, rewards ``[T]``, and the terminated and truncated flags of each step."""
    observation = env.unwrapped.state.astype(np.float32)
    states, rewards, terminated, truncated = [], [], [], []
    for action in actions:
        states.append(observation)
        observation, reward, done, cut, _ = env.step(action)
        rewards.append(reward)
        terminated.append(done)
        truncated.append(cut)
    return np.array(states), np.array(rewards), terminated, truncated


def test_it_never_terminates_and_its_return_is_the_count_of_in_limit_states():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's "step() after terminated = True" warning included
        env = gym.make(FIXED_HORIZON_CARTPOLE_ID)
        env.reset(seed=0)
        env.action_space.seed(0)
        states, rewards, terminated, truncated = roll(env, [env.action_space.sample() for _ in range(200)])
    assert not any(terminated)
    # Truncated at the 200th step only.
    assert truncated == [False] * 199 + [True]
    # Each step scores the state it acted in; a random policy drops the pole, so both rewards occur.
    np.testing.assert_array_equal(rewards, hand_count(states))
    assert 0 < rewards.sum() < 200


def test_the_data_labeller_and_the_env_share_the_upright_rule():
    env = FixedHorizonCartPole(horizon=200)
    env.reset(seed=1)
    states, rewards, _, _ = roll(env, [0] * 60 + [1] * 140)  # pushed left, then right: out of the limits and on
    labels = CartPoleUprightReward()(torch.from_numpy(states), torch.zeros(len(states)))
    np.testing.assert_array_equal(labels.numpy(), rewards)
    assert 0 < rewards.sum() < 200


@pytest.mark.parametrize(("x", "theta", "expected"), [
    (2.4 + 1e-10, 0.0, 1.0),  # past the limit in float64, on it in the float32 the agent and the labeller see
    (-2.4, math.radians(12), 1.0), (2.41, 0.0, 0.0), (0.0, math.radians(12.01), 0.0)])
def test_a_state_on_the_limits_counts_as_inside_for_the_env_and_the_labeller_alike(x, theta, expected):
    env = FixedHorizonCartPole(horizon=5)
    env.reset(seed=0)
    env.state = np.array([x, 0.0, theta, 0.0])
    assert env.step(0)[1] == expected
    observation = torch.tensor([[x, 0.0, theta, 0.0]], dtype=torch.float32)
    assert float(CartPoleUprightReward()(observation, torch.zeros(1))[0]) == expected


def test_a_cart_that_starts_outside_and_comes_back_in_scores_again():
    env = FixedHorizonCartPole(horizon=20)
    env.reset(seed=0)
    # Outside the track at x = 2.5, moving left at 1.5 per second with the pole upright: back in after 4 steps.
    env.unwrapped.state = np.array([2.5, -1.5, 0.0, 0.0])
    states, rewards, terminated, _ = roll(env, [0, 1] * 5)
    np.testing.assert_array_equal(rewards, hand_count(states))
    assert rewards[0] == 0.0 and states[0, 0] == np.float32(2.5)
    first_in = int(np.argmax(rewards))
    assert first_in >= 1 and rewards[first_in:].all() and not any(terminated)


def test_the_side_start_puts_the_cart_at_the_edge_and_the_standard_start_is_gymnasiums():
    for seed in range(20):
        side, _ = FixedHorizonCartPole(start="side").reset(seed=seed)
        assert 2.35 <= side[0] <= 2.45
        assert np.all(np.abs(side[1:]) <= 0.05)
        standard, _ = FixedHorizonCartPole().reset(seed=seed)
        np.testing.assert_array_equal(standard, gym.make("CartPole-v1").reset(seed=seed)[0])


@pytest.mark.parametrize("start", ["standard", "side"])
def test_it_passes_gymnasiums_and_sb3s_env_checkers(start):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # pygame is not installed here, and rendering is gymnasium's CartPole's, unchanged.
        check_env(gym.make(FIXED_HORIZON_CARTPOLE_ID, start=start).unwrapped, skip_render_check=True)
        sb3_check_env(FixedHorizonCartPole(start=start))


class EndsAtThirdStep(gym.Env):
    """An env that terminates at its third step (reward = the step number)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.steps += 1
        return np.zeros(1, dtype=np.float32), float(self.steps), self.steps >= 3, False, {}


def test_any_other_env_runs_on_past_its_termination_to_the_horizon():
    env_id = "ddt_lightning_tests/EndsAtThirdStep-v0"
    gym.register(env_id, entry_point=EndsAtThirdStep)
    try:
        env = policy_env(env_id, horizon=5)
        env.reset(seed=0)
        steps = [env.step(0) for _ in range(5)]
    finally:
        del gym.registry[env_id]
    assert [reward for _, reward, _, _, _ in steps] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert [terminated for _, _, terminated, _, _ in steps] == [False] * 5
    assert [truncated for _, _, _, truncated, _ in steps] == [False] * 4 + [True]


@pytest.mark.parametrize("env_id", ["CartPole-v0", "CartPole-v1"])
def test_cartpole_maps_to_the_fixed_horizon_env(env_id):
    env = policy_env(env_id, horizon=30, start="side")
    assert isinstance(env.unwrapped, FixedHorizonCartPole)
    assert (env.unwrapped.horizon, env.unwrapped.start) == (30, "side")
    assert has_side_start(env_id)


def test_a_side_start_elsewhere_fails_in_one_line():
    assert not has_side_start("MountainCar-v0")
    with pytest.raises(ConfigError, match=r"^start must be 'standard' for MountainCar-v0, which has no side start "
                                          r"but got 'side'\.$"):
        policy_env("MountainCar-v0", horizon=10, start="side")
    with pytest.raises(ConfigError, match=r"^start must be one of \{'standard', 'side'\} but got 'edge'\.$"):
        policy_env("CartPole-v1", horizon=10, start="edge")
