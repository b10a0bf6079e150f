"""``ddt-lightning policy``: train policies on a learned reward (or plan on it), and judge them by the true reward.

The config and the flags are checked first, then the reward is loaded and checked against the env; only then are
torch and SB3 imported and runs started. Every bad input is one ``error:`` line and exit status 2, before any
training.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ddt_lightning.checks import ConfigError, exit_2_on_config_error, first_line, require
from ddt_lightning.config_files import import_modules, use_tracking_flag
from ddt_lightning.entry import CommandParser, help_description

if TYPE_CHECKING:
    from ddt_lightning.policy.config import PlanningConfig, PPOConfig
    from ddt_lightning.reward import LearnedReward

def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; each one, when given, replaces the config's value."""
    parser = CommandParser(prog="ddt-lightning policy", description=help_description(__doc__))
    parser.add_argument("--config", required=True,
                        help="the policy config (YAML): configs/policy_cartpole.yaml or configs/policy_mnist.yaml")
    reward = parser.add_mutually_exclusive_group(required=True)
    reward.add_argument("--reward-ckpt", help="the reward's checkpoint (a best-*.ckpt written by `ddt-lightning fit`)")
    reward.add_argument("--reward-run", help="the reward's MLflow run id (its best checkpoint is used)")
    parser.add_argument("--seeds", type=int, help="training seeds 0..N-1 per variant")
    parser.add_argument("--timesteps", type=int, help="PPO env steps per run")
    parser.add_argument("--variants", help="comma-separated: true,soft,hard[,mlp] (planning: soft,hard)")
    parser.add_argument("--mlp-ckpt", help="the MLP reward's checkpoint (fit with configs/cartpole_mlp.yaml), for mlp")
    parser.add_argument("--start", help="standard or side (CartPole: the cart starts at the track's edge)")
    parser.add_argument("--workers", type=int, help="runs at once, each in its own process")
    parser.add_argument("--resume", metavar="PARENT_RUN_ID",
                        help="a parent run of an earlier call with these settings: run only its unfinished runs")
    parser.add_argument("--tracking-uri", help="MLflow store (default: MLFLOW_TRACKING_URI, else the config's)")
    parser.add_argument("--experiment", help="MLflow experiment (default: the config's, else <reward's>-policy)")
    parser.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                        help="import MODULE first: the module of a labeller or reward net of your own that the reward "
                             "names (repeatable)")
    parser.add_argument("--verbose", action="store_true", help="also print SB3's and the libraries' own output")
    return parser


def load_config(args: argparse.Namespace) -> PPOConfig | PlanningConfig:
    """The config with the flags applied (``ConfigError`` on a bad value)."""
    from ddt_lightning.policy.config import load_policy_config, parse_variants

    return load_policy_config(
        args.config, seeds=args.seeds, timesteps=args.timesteps, start=args.start, workers=args.workers,
        variants=None if args.variants is None else parse_variants(args.variants),
        tracking_uri=args.tracking_uri, experiment=args.experiment)


def reward_argument(args: argparse.Namespace) -> tuple[str, str]:
    """``(flag, value)`` of the reward source."""
    return ("--reward-ckpt", args.reward_ckpt) if args.reward_ckpt is not None else ("--reward-run", args.reward_run)


def check_ppo_reward(config: PPOConfig, reward: LearnedReward, mlp: LearnedReward | None, flag: str) -> None:
    """Fail in one line unless the reward (and the MLP reward) can train PPO policies as configured."""
    from ddt_lightning.policy.envs import make_true_env
    from ddt_lightning.reward.wrappers import require_env_fits

    data_class = reward.data_config.get("class_path", "").rpartition(".")[2]
    hint = ("it plans with configs/policy_mnist.yaml" if is_gridworld_reward(reward) else
            "its data were rolled out in no env to train in")
    require(reward.env_id is not None, flag, "a reward fit on a gymnasium env (GymPreferenceDataModule data) for "
            f"a ppo config (a {data_class} reward: {hint})", given_source(reward, flag))
    # soft and hard are the tree's two readings: a reward net without a hard one (the MLP) is the mlp variant's.
    if not reward.net.has_hard_reward:
        raise ConfigError(f"{flag} must be a tree reward, which has a hard reading (an MLP reward goes in --mlp-ckpt, "
                          f"for the mlp variant) but got {given_source(reward, flag)!r}, a "
                          f"{type(reward.net).__name__}.")
    # And the other way round: a tree given as the neural baseline would train a second soft-tree policy as "mlp".
    if mlp is not None and mlp.net.has_hard_reward:
        raise ConfigError(f"--mlp-ckpt must be a neural reward, which has no hard reading (an MLP, fit with "
                          f"configs/cartpole_mlp.yaml; a tree goes in {flag}) but got {mlp.source!r}, a "
                          f"{type(mlp.net).__name__}.")
    # Making the env refuses a side start on an env that has none.
    env = make_true_env(reward.env_id, config.horizon, config.start, reward.true_reward())
    try:
        # The tree scores every evaluation (its learned return), whichever variants train.
        require_env_fits(reward, env.observation_space, hard="hard" in config.variants)
        if mlp is not None:
            require(mlp.env_id == reward.env_id, "--mlp-ckpt", f"a reward fit on {reward.env_id}, as the tree's",
                    mlp.source)
            require_env_fits(mlp, env.observation_space)
    finally:
        env.close()
    check_ppo_arguments(config, reward)


def check_ppo_arguments(config: PPOConfig, reward: LearnedReward) -> None:
    """Fail in one line unless SB3's PPO takes the config's settings (built once on the env, not trained)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ddt_lightning.policy.config import PPO_RULES, SCHEDULED
    from ddt_lightning.policy.envs import true_env_factory

    venv = DummyVecEnv([true_env_factory(reward.env_id, config.horizon, config.start, reward.true_reward())]
                       * config.n_envs)
    try:
        PPO(env=venv, **config.ppo_arguments())
    except (TypeError, ValueError, AssertionError, KeyError) as error:
        # The other settings were checked as the config was read: show only those SB3 alone can judge.
        unchecked = {key: value for key, value in config.ppo.items() if key not in PPO_RULES and key not in SCHEDULED}
        raise ConfigError(f"ppo must be settings that SB3's PPO takes but got {unchecked} "
                          f"({first_line(error)}).") from None
    finally:
        venv.close()


def is_gridworld_reward(reward: LearnedReward) -> bool:
    """Whether the reward was fit on MNIST gridworld data (what a planning config plans on)."""
    init_args = reward.data_config.get("init_args") or {}
    return (reward.data_config.get("class_path", "").endswith("MNISTPreferenceDataModule")
            and init_args.get("mode", "gridworld") == "gridworld")


def given_source(reward: LearnedReward, flag: str) -> str:
    """The reward as the user named it: the run id for ``--reward-run``, else the checkpoint path."""
    return reward.run_id if flag == "--reward-run" and reward.run_id else str(reward.source)


def check_planning_reward(reward: LearnedReward, flag: str) -> None:
    """Fail in one line unless the reward was fit on MNIST gridworld data."""
    require(is_gridworld_reward(reward), flag,
            "a reward fit on the MNIST gridworld (MNISTPreferenceDataModule, mode gridworld) for a planning config",
            given_source(reward, flag))


@exit_2_on_config_error
def main(argv: list[str]) -> int:
    """Run ``ddt-lightning policy``; a bad input is one ``error:`` line and exit status 2."""
    args = build_parser().parse_args(argv)
    with use_tracking_flag(args.tracking_uri):
        import_modules(args.imports, "--import")
        config = load_config(args)
        require(config.method == "ppo" or args.mlp_ckpt is None, "--mlp-ckpt",
                "left out with a planning config", args.mlp_ckpt)
        require(config.method == "planning" or "mlp" not in config.variants or args.mlp_ckpt is not None,
                "--mlp-ckpt", "given with the mlp variant (a reward fit with configs/cartpole_mlp.yaml)", None)
        require(args.mlp_ckpt is None or "mlp" in config.variants, "variants", "a list with mlp when --mlp-ckpt "
                "is given", list(config.variants))
        from ddt_lightning.policy.console import policy_console

        with policy_console(args.verbose):
            return _run(args, config)


def _run(args: argparse.Namespace, config: PPOConfig | PlanningConfig) -> int:
    from ddt_lightning.reward import load_reward
    from ddt_lightning.tracking import check_tracking_server, resolve_tracking_uri

    tracking_uri = resolve_tracking_uri(config.tracking.uri)
    check_tracking_server(tracking_uri)
    flag, source = reward_argument(args)
    reward = load_reward(source, tracking_uri=tracking_uri, arg=flag)
    if config.method == "planning":
        from ddt_lightning.policy.gridworld import run_planning

        check_planning_reward(reward, flag)
        return run_planning(config, reward, tracking_uri, args.resume)
    mlp = load_reward(args.mlp_ckpt, tracking_uri=tracking_uri, arg="--mlp-ckpt") if "mlp" in config.variants \
        else None
    check_ppo_reward(config, reward, mlp, flag)
    from ddt_lightning.policy.ppo import run_ppo

    return run_ppo(config, reward, mlp, tracking_uri, args.resume, args.verbose, tuple(args.imports))
