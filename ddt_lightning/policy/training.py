"""One run: SB3 PPO on one reward variant and seed, then its evaluation by the true reward.

The training env is ``DummyVecEnv`` of the true-reward env (:mod:`ddt_lightning.policy.envs`), then
``VecMonitor``, then, for the learned variants, :class:`~ddt_lightning.reward.LearnedRewardVecEnvWrapper`. The
monitor sits below the learned reward, so SB3's episode statistics (``rollout/ep_rew_mean``: the learning curve)
are true returns while PPO learns from the learned reward.

A run only computes: it writes the learning curve to its MLflow run (through SB3's logger) and the policy zip to a
folder, and returns every number. The launcher makes and closes the runs and logs the rest.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from mlflow.tracking import MlflowClient
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor

from ddt_lightning.config_files import import_modules
from ddt_lightning.policy.config import PPOConfig
from ddt_lightning.policy.envs import true_env_factory
from ddt_lightning.policy.evaluation import Evaluation, RandomPolicy, StateBox, evaluate, sb3_policy
from ddt_lightning.policy.results import RunResult
from ddt_lightning.policy.sb3_outputs import MLflowOutputFormat, ReturnCurve
from ddt_lightning.reward import LearnedReward, LearnedRewardVecEnvWrapper, load_reward
from ddt_lightning.tracking import store_uri

# Which learned reward (and reading) each variant trains on; "true" trains on the env's reward.
VARIANT_REWARDS = {"true": None, "soft": ("tree", False), "hard": ("tree", True), "mlp": ("mlp", False)}


@dataclass(frozen=True)
class RunJob:
    """What one run needs, as plain picklable values (worker processes get it pickled).

    Attributes:
        variant: ``true``, ``soft``, ``hard`` or ``mlp``.
        seed: PPO's seed (and its training envs' first reset seeds ``seed + i``).
        config: the checked policy config.
        rewards: checkpoint file of each reward: ``{"tree": path, "mlp": path}`` (mlp only with that variant).
        boxes: the training-state range of each reward, for the out-of-range share.
        tracking_uri: the MLflow store of ``run_id``.
        run_id: the run's MLflow (child) run, made by the launcher.
        out_dir: folder for the policy zip.
        verbose: print SB3's own output.
        imports: modules to import first (``--import``: a labeller of the user's own that the reward names).
    """

    variant: str
    seed: int
    config: PPOConfig
    rewards: dict[str, str]
    boxes: dict[str, StateBox]
    tracking_uri: str
    run_id: str
    out_dir: str
    verbose: bool = False
    imports: tuple[str, ...] = ()

    @property
    def judge(self) -> str:
        """The reward whose learned return the evaluation reports: the MLP for ``mlp``, else the tree."""
        return "mlp" if self.variant == "mlp" else "tree"


class CheckEachStep(BaseCallback):
    """Call ``check`` after every vector step: where a deferred Ctrl-C is raised, outside any MLflow write."""

    def __init__(self, check: Callable[[], None]) -> None:
        super().__init__()
        self.check = check

    def _on_step(self) -> bool:
        self.check()
        return True


# Loaded rewards by checkpoint file: a launcher that runs its jobs itself loads each once.
_LOADED: dict[str, LearnedReward] = {}


def loaded_reward(path: str) -> LearnedReward:
    """The reward of a checkpoint file, loaded once per process."""
    if path not in _LOADED:
        _LOADED[path] = load_reward(path)
    return _LOADED[path]


def training_env(job: RunJob) -> VecEnv:
    """The vector env of a run: n_envs true-reward envs, the monitor, then the variant's learned reward."""
    make_env = policy_env_maker(job.config, loaded_reward(job.rewards["tree"]))
    venv: VecEnv = VecMonitor(DummyVecEnv([make_env] * job.config.n_envs))
    choice = VARIANT_REWARDS[job.variant]
    if choice is not None:
        name, hard = choice
        venv = LearnedRewardVecEnvWrapper(venv, loaded_reward(job.rewards[name]), hard=hard)
    return venv


def sb3_logger(client: MlflowClient, run_id: str, curve: ReturnCurve, verbose: bool) -> Logger:
    """SB3's logger writing to the MLflow run and the curve (and the console when ``verbose``)."""
    formats: list[Any] = [MLflowOutputFormat(client, run_id), curve]
    if verbose:
        formats.append(HumanOutputFormat(sys.stdout))
    return Logger(folder=None, output_formats=formats)


def train_and_evaluate(job: RunJob, check_interrupt: Callable[[], None] | None = None) -> RunResult:
    """Train PPO for the job's variant and seed, save the policy, and evaluate it by the true reward.

    ``check_interrupt`` is called after every vector step (the launcher's deferred Ctrl-C).
    """
    started = time.perf_counter()
    import_modules(job.imports, "--import")  # a worker process starts without the launcher's imports
    threads = torch.get_num_threads()
    # The policy and value nets are tiny: more intra-op threads only add barrier waits (docs/performance.md).
    torch.set_num_threads(1)
    venv = training_env(job)
    curve = ReturnCurve()
    logger = sb3_logger(MlflowClient(store_uri(job.tracking_uri)), job.run_id, curve, job.verbose)
    try:
        model = PPO(env=venv, seed=job.seed, verbose=1 if job.verbose else 0, **job.config.ppo_arguments())
        model.set_logger(logger)
        callback = CheckEachStep(check_interrupt) if check_interrupt is not None else None
        learn_started = time.perf_counter()
        model.learn(total_timesteps=job.config.timesteps, callback=callback)
        env_steps_per_s = model.num_timesteps / (time.perf_counter() - learn_started)
    finally:
        # The curve so far reaches the run even when training stopped early.
        logger.close()
        venv.close()
        torch.set_num_threads(threads)
    path = Path(job.out_dir) / f"{job.variant}-seed{job.seed}.zip"
    model.save(path)
    evaluation = evaluate_policy(job, sb3_policy(model))
    return RunResult(job.variant, job.seed, job.run_id, evaluation, tuple(curve.timesteps), tuple(curve.values),
                     str(path), time.perf_counter() - started, env_steps_per_s)


def evaluate_policy(job: RunJob, policy: Callable) -> Evaluation:
    """The job's evaluation episodes of ``policy``, scored by the true reward and the judging learned reward."""
    return evaluate_on(job.config, loaded_reward(job.rewards["tree"]), loaded_reward(job.rewards[job.judge]),
                       job.boxes[job.judge], policy)


def evaluate_on(config: PPOConfig, tree: LearnedReward, judge: LearnedReward, box: StateBox,
                policy: Callable) -> Evaluation:
    """``config.eval`` episodes of ``policy`` in the tree's env, scored by the true reward and ``judge``."""
    return evaluate(policy_env_maker(config, tree), policy, config.eval.episodes, config.eval.seed, config.horizon,
                    judge, judge.features, box)


def policy_env_maker(config: PPOConfig, tree: LearnedReward) -> Callable:
    """A maker of the true-reward env of the tree's gym env, at the config's horizon and start."""
    return true_env_factory(tree.env_id, config.horizon, config.start, tree.true_reward())


def evaluate_random(config: PPOConfig, tree: LearnedReward, box: StateBox, seed: int) -> Evaluation:
    """The random policy seeded with ``seed``, evaluated as the trained ones are: the floor of the table."""
    make_env = policy_env_maker(config, tree)
    env = make_env()
    try:
        policy = RandomPolicy(env.action_space, seed)
    finally:
        env.close()
    return evaluate_on(config, tree, tree, box, policy)
