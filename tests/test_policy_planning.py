"""Exact planning in the MNIST gridworld: hand-solved grids, agreement with the env's rollouts, the MNIST scoring."""

import itertools

import numpy as np
import pytest
import torch

from ddt_lightning.checks import ConfigError
from ddt_lightning.data import MNISTPreferenceDataModule
from ddt_lightning.envs.mnist_gridworld import MOVES, MNISTGridworldEnv
from ddt_lightning.policy.planning import (
    ENV_SETTINGS,
    GridDynamics,
    GridPlanResult,
    plan_on_learned_reward,
    policy_values,
    random_policy_values,
    value_iteration,
)
from test_mnist import fake_digits, mnist_root  # noqa: F401  (mnist_root is a fixture)

LABELS = np.arange(40) % 10
IMAGES = fake_digits(LABELS, np.random.default_rng(0))


def make_env(grid_size: int, max_steps: int, **settings) -> MNISTGridworldEnv:
    """A gridworld over the 40 fake digit images above."""
    return MNISTGridworldEnv(grid_size, tuple(range(10)), max_steps=max_steps, images=IMAGES, labels=LABELS,
                             **settings)


def bar_digit(observations: torch.Tensor) -> torch.Tensor:
    """The digit that :func:`fake_digits` drew in each image ``[B, 1, 28, 28]``: its bright bar is on row 2d + 4."""
    rows = observations[:, 0, :, 4:24].float().mean(-1)
    return ((rows.argmax(-1) - 4) // 2).double()


def brute_force_value(rewards: np.ndarray, horizon: int, terminal: tuple[int, int]) -> float:
    """The best return over every action sequence from the top-left cell, stepping as the env does."""
    best, last = -np.inf, rewards.shape[0] - 1
    for actions in itertools.product(range(len(MOVES)), repeat=horizon):
        cell, total = (0, 0), 0.0
        for action in actions:
            total += rewards[cell]
            cell = (min(max(cell[0] + MOVES[action][0], 0), last), min(max(cell[1] + MOVES[action][1], 0), last))
            if cell == terminal:
                break
        best = max(best, total)
    return best


# 3x3 grids, the agent top-left, the terminal bottom-right (its reward, 50 or 100 here, is never collected).
FARM = np.array([[1.0, 2.0, 0.0], [0.0, -4.0, 0.0], [3.0, -1.0, 50.0]])
COSTLY = np.array([[-1.0, -1.0, -1.0], [-1.0, -4.0, -1.0], [-1.0, -1.0, 100.0]])
HAND_SOLVED = {
    # 6 steps. Down, down to the 3 (collecting 1 + 0), then 4 steps bumping the wall there: 1 + 0 + 4 * 3 = 13.
    # Farming the 2 instead: 1 + 5 * 2 = 11; visiting the 2 first and then the 3: 1 + 2 + 1 + 0 + 3 + 3 = 10.
    # So V_0(top-left) = 13 and the first move is down (2).
    "farm a wall cell": (FARM, 6, 13.0, 2),
    # Every cell costs; the shortest way out (4 steps) around the -4: right, right, down, down -> -4 (the
    # terminal's 100 is not collected); staying 6 steps costs -6, crossing the centre -7. First move right (1).
    "leave by the cheapest path": (COSTLY, 6, -4.0, 1),
    # 3 steps cannot reach the terminal (4 are needed): any 3 cells off the centre, -3. Up (0) stays on a -1
    # and wins the tie with right and left.
    "truncated before the exit": (COSTLY, 3, -3.0, 0),
}


@pytest.mark.parametrize("rewards, horizon, value, first_action", HAND_SOLVED.values(), ids=HAND_SOLVED.keys())
def test_value_iteration_on_a_hand_solved_3x3_grid(rewards, horizon, value, first_action):
    dynamics = GridDynamics.of(make_env(3, horizon))
    plan = value_iteration(rewards[None], dynamics)
    assert plan.policy.shape == plan.values.shape == (1, horizon, 3, 3)
    assert plan.values[0, 0, 0, 0] == value
    assert plan.policy[0, 0, 0, 0] == first_action
    # An independent check: the best of all 4^H action sequences.
    assert brute_force_value(rewards, horizon, dynamics.terminal) == value
    # The greedy policy's own value is the optimum.
    assert policy_values(plan.policy, rewards[None], dynamics)[0, 0, 0, 0] == value


def test_the_uniform_random_policy_on_a_2x2_grid_by_hand():
    rewards = np.array([[[1.0, 2.0], [4.0, 100.0]]])  # the terminal's 100 is never collected
    # Successors of (0,0): up (0,0), right (0,1), down (1,0), left (0,0); of (0,1): (0,1), (0,1), T, (0,0);
    # of (1,0): (0,0), T, (1,0), (1,0). With 3 steps, V_2 = r = (1, 2, 4) and V(T) = 0:
    # V_1(0,0) = 1 + (1 + 2 + 4 + 1) / 4 = 3,  V_1(0,1) = 2 + (2 + 2 + 0 + 1) / 4 = 3.25,
    # V_1(1,0) = 4 + (1 + 0 + 4 + 4) / 4 = 6.25,  V_0(0,0) = 1 + (3 + 3.25 + 6.25 + 3) / 4 = 4.875.
    values = random_policy_values(rewards, GridDynamics.of(make_env(2, 3)))
    assert values[0, 2].tolist() == [[1.0, 2.0], [4.0, 0.0]]
    assert values[0, 1].tolist() == [[3.0, 3.25], [6.25, 0.0]]
    assert values[0, 0, 0, 0] == 4.875


def rollout(env: MNISTGridworldEnv, seed: int, policy: np.ndarray) -> tuple[float, int, bool]:
    """Return, steps and termination of one episode of the time-indexed ``policy [H, N, N]`` in the env itself."""
    _, info = env.reset(seed=seed)
    total, steps, done, terminated = 0.0, 0, False, False
    while not done:
        _, reward, terminated, truncated, info = env.step(int(policy[(steps, *info["position"])]))
        total, steps, done = total + reward, steps + 1, terminated or truncated
    return total, steps, terminated


@pytest.mark.parametrize("digit_rewards", [None, {d: float(d) - 6.0 for d in range(10)}],
                         ids=["digits", "costly digits"])
def test_the_planned_dynamics_are_the_envs(digit_rewards):
    env = make_env(4, 12, digit_rewards=digit_rewards)
    dynamics, seeds = GridDynamics.of(env), range(12)
    true_rewards = []
    for seed in seeds:
        env.reset(seed=seed)
        true_rewards.append(env.reward_table[env.grid_labels])
    true_rewards = np.stack(true_rewards)
    # Plans on other rewards wander (noise) or leave (costly noise); each one's exact value under the true reward
    # is its return in the env.
    noise = np.random.default_rng(1).normal(size=true_rewards.shape)
    endings = set()
    for planned_on in (true_rewards, noise, noise - 3.0):
        policy = value_iteration(planned_on, dynamics).policy
        values = policy_values(policy, true_rewards, dynamics)
        for grid, seed in enumerate(seeds):
            total, steps, terminated = rollout(env, seed, policy[grid])
            assert total == pytest.approx(values[grid, 0, 0, 0], abs=1e-9), seed
            endings.add((terminated, steps == env.max_steps))
    # Both endings were met: reaching the terminal, and truncation at max_steps.
    assert endings == {(True, False), (False, True)}


def test_the_random_policys_exact_value_matches_env_rollouts():
    env = make_env(3, 8)
    env.reset(seed=5)
    exact = random_policy_values(env.reward_table[env.grid_labels][None], GridDynamics.of(env))[0, 0, 0, 0]
    rng, returns = np.random.default_rng(0), []
    for _ in range(3000):
        env.reset(seed=5)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(int(rng.integers(len(MOVES))))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    # Within 4 standard errors of the sampled mean.
    assert abs(np.mean(returns) - exact) < 4 * np.std(returns) / np.sqrt(len(returns))


def test_planning_on_the_true_reward_reaches_the_optimum_and_random_falls_short():
    result = plan_on_learned_reward(bar_digit, bar_digit, num_grids=30, seed=7, grid_size=5, max_steps=20,
                                    images=IMAGES, labels=LABELS)
    assert result.seeds.tolist() == list(range(7, 37))
    assert np.array_equal(result.soft, result.optimal) and np.array_equal(result.hard, result.optimal)
    summary = result.summary()
    assert summary["pct_optimal/soft"] == summary["pct_optimal/hard"] == 100.0
    assert 0 < summary["pct_optimal/random"] < 100 and summary["grids"] == 30
    # Each grid's optimum is the value iteration of the env's own grid from that seed.
    env = make_env(5, 20)
    env.reset(seed=9)
    optimum = value_iteration(env.reward_table[env.grid_labels][None], GridDynamics.of(env)).values[0, 0, 0, 0]
    assert result.optimal[2] == optimum


def test_a_reversed_reward_plans_worse_than_random():
    result = plan_on_learned_reward(lambda images: -bar_digit(images), num_grids=30, grid_size=5, max_steps=20,
                                    images=IMAGES, labels=LABELS)
    assert result.hard is None and "pct_optimal/hard" not in result.summary()
    assert (result.soft < result.random).all()
    columns = result.per_grid()
    assert list(columns) == ["seed", "optimal", "soft", "pct_optimal/soft", "random", "pct_optimal/random"]
    assert all(len(column) == 30 for column in columns.values())
    assert columns["pct_optimal/soft"][4] == pytest.approx(100 * columns["soft"][4] / columns["optimal"][4])


def test_the_hard_plan_is_made_on_the_hard_reward():
    result = plan_on_learned_reward(bar_digit, lambda images: -bar_digit(images), num_grids=10, grid_size=5,
                                    max_steps=20, images=IMAGES, labels=LABELS)
    assert np.array_equal(result.soft, result.optimal)
    assert (result.hard < result.random).all()


def test_a_grid_whose_optimal_value_is_not_positive_has_no_percent_and_is_left_out_of_the_mean():
    result = GridPlanResult(optimal=np.array([0.0, 10.0, -2.0]), soft=np.array([-3.0, 5.0, -4.0]), hard=None,
                            random=np.array([-1.0, 2.0, -8.0]), seeds=np.arange(3), seconds=0.0)
    percent = result.percent(result.soft)
    assert np.isnan(percent[0]) and np.isnan(percent[2]) and percent[1] == 50.0
    assert result.summary()["pct_optimal/soft"] == 50.0 and result.summary()["pct_optimal/random"] == 20.0


def test_each_distinct_cell_image_is_scored_once_in_one_batch():
    calls = []

    def counting(images: torch.Tensor) -> torch.Tensor:
        calls.append(images)
        return bar_digit(images)

    plan_on_learned_reward(counting, num_grids=20, grid_size=5, max_steps=10, images=IMAGES, labels=LABELS)
    (images,) = calls
    assert images.dtype == torch.uint8 and images.shape[1:] == (1, 28, 28)
    assert len({image.numpy().tobytes() for image in images}) == images.shape[0]


def test_the_cells_come_from_the_mnist_test_split(mnist_root):  # noqa: F811
    root, written = mnist_root
    seen = []
    plan_on_learned_reward(lambda images: seen.append(images) or bar_digit(images), num_grids=5, grid_size=3,
                           max_steps=6, root=root, download=False)
    test_images = {image.tobytes() for image in written["t10k"][0]}
    assert all(image[0].numpy().tobytes() in test_images for image in seen[0])


def test_the_env_settings_are_named_as_the_mnist_data_names_them():
    import inspect

    planner, data = (inspect.signature(f).parameters for f in (plan_on_learned_reward, MNISTPreferenceDataModule))
    assert set(ENV_SETTINGS) <= set(planner) & set(data)
    # A data module's settings go straight through: 7 steps on 5x5 grids of 3s and 7s. The exit is 8 moves away,
    # so every return sums exactly 7 cells of 3 or 7: 21 + 4k for k = 0..7.
    data = MNISTPreferenceDataModule(digits=[3, 7], max_steps=7)
    result = plan_on_learned_reward(bar_digit, num_grids=20, **{key: data.hparams[key] for key in ENV_SETTINGS},
                                    images=IMAGES, labels=LABELS)
    assert set(result.optimal.tolist()) <= {21.0 + 4 * k for k in range(8)} and result.optimal.max() > 21


@pytest.mark.parametrize("reward, message", [
    (lambda images: torch.zeros(3), "reward must be a callable returning one reward per image ("),
    (None, "num_grids must be an integer >= 1 but got 0."),
])
def test_bad_input_fails_with_one_line(reward, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        plan_on_learned_reward(reward, num_grids=0 if reward is None else 2, images=IMAGES, labels=LABELS)
