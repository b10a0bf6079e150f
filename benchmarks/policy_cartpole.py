"""Policies on the CartPole paper reward, as a user runs them: ``policy`` from the standard and the side start, and
the cost of the learned reward inside PPO.

    python -m benchmarks.policy_cartpole [--reward-ckpt CKPT] [--mlp-ckpt CKPT] [--seeds 5] [--timesteps T]
                                         [--workers 2] [--overhead-steps 2048] [--overhead-rounds 5]

Without ``--reward-ckpt`` it first fits ``configs/cartpole.yaml`` (and, for the mlp variant, without
``--mlp-ckpt``, ``configs/cartpole_mlp.yaml``) in a fresh working folder. Then, each in a fresh process whose
MLflow store is in that folder:

- the standard-start call: ``python -m ddt_lightning policy --config configs/policy_cartpole.yaml --variants
  true,soft,hard,mlp --workers 2`` (4 variants x 5 seeds), its wall time, and per variant the IQM of the true return
  with its 95% CI, the % of the true-reward policy and the per-seed means;
- the side-start call (``--start side``, true, soft and hard at least), the same numbers and the misalignment
  sentence;
- the overhead, in this process: PPO env steps/s on the true reward and, side by side, with the learned-reward
  wrapper (soft and hard), ``--overhead-steps`` steps each, ``--overhead-rounds`` rounds in alternating order; the
  median of the per-round ratios.

The result is merged into ``benchmarks/results.json`` as the section ``policy_cartpole``, with each call's command.
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

ROOT = Path(__file__).resolve().parent.parent
POLICY_CONFIG = "configs/policy_cartpole.yaml"
TARGETS = {"standard_iqm": 190.0, "side_true_iqm": 150.0, "side_learned_over_true": 0.3, "call_seconds": 1800.0,
           "overhead_ratio": 0.85}


def environment(workdir: Path) -> dict[str, str]:
    """This environment with the checkout importable and MLflow pointed at the store in ``workdir``."""
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{workdir / 'mlruns' / 'mlflow.db'}")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def run_command(arguments: list[str], workdir: Path, log: Path) -> float:
    """Run ``python -m ddt_lightning <arguments>`` in ``workdir``; its wall seconds (the log keeps its output)."""
    started = time.perf_counter()
    with open(log, "w") as handle:
        subprocess.run([sys.executable, "-m", "ddt_lightning", *arguments], cwd=workdir, env=environment(workdir),
                       stdout=handle, stderr=subprocess.STDOUT, check=True)
    return time.perf_counter() - started


def fit_reward(config: str, workdir: Path, extra: list[str]) -> Path:
    """Fit ``config`` in ``workdir`` (CPU) and return the run's best checkpoint."""
    before = set((workdir / "mlruns").glob("*/*/checkpoints/best-*.ckpt"))
    run_command(["fit", "--config", str(ROOT / config), "--trainer.accelerator", "cpu", *extra], workdir,
                workdir / f"fit-{Path(config).stem}.log")
    found = sorted(set((workdir / "mlruns").glob("*/*/checkpoints/best-*.ckpt")) - before)
    if not found:
        raise RuntimeError(f"fitting {config} wrote no best checkpoint under {workdir / 'mlruns'}.")
    return found[-1]


def newest_parent_results(workdir: Path) -> dict[str, Any]:
    """``policy/results.json`` of the store's newest policy parent run."""
    import mlflow.artifacts
    from mlflow.tracking import MlflowClient

    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # a bar per tiny file read back
    client = MlflowClient(environment(workdir)["MLFLOW_TRACKING_URI"])
    experiments = [e.experiment_id for e in client.search_experiments()]
    (parent,) = client.search_runs(experiments, "tags.`ddt_policy.role` = 'parent'",
                                   order_by=["attributes.start_time DESC"], max_results=1)
    return mlflow.artifacts.load_dict(f"{parent.info.artifact_uri}/policy/results.json")


def call_summary(results: dict[str, Any], seconds: float, command: str) -> dict[str, Any]:
    """What a call measured: its command and time, per variant the aggregates and per-seed means."""
    per_seed: dict[str, list[float]] = {}
    for run in results["runs"]:
        per_seed.setdefault(run["variant"], []).append(run["eval"]["true_return_mean"])
    return {"command": command, "seconds": seconds, "parent_run_id": results["parent_run_id"],
            "aggregates": results["aggregates"], "p_soft_beats_hard": results["p_soft_beats_hard"],
            "per_seed_true_return": per_seed,
            "random_per_seed_true_return": [row["true_return_mean"] for row in results["random"]],
            **({"misalignment": results["misalignment"]} if "misalignment" in results else {})}


def policy_call(workdir: Path, reward: Path, mlp: Path | None, variants: list[str], flags: list[str],
                name: str) -> dict[str, Any]:
    """Run one ``policy`` call and summarise it."""
    arguments = ["policy", "--config", str(ROOT / POLICY_CONFIG), "--reward-ckpt", str(reward),
                 "--variants", ",".join(variants), *flags]
    if mlp is not None and "mlp" in variants:
        arguments += ["--mlp-ckpt", str(mlp)]
    seconds = run_command(arguments, workdir, workdir / f"policy-{name}.log")
    # As run from the repository root (the process ran in the working folder, with absolute paths).
    shown = " ".join(["python -m ddt_lightning", *(shlex.quote(arg) for arg in arguments)]).replace(
        str(ROOT / POLICY_CONFIG), POLICY_CONFIG)
    return call_summary(newest_parent_results(workdir), seconds, shown)


def overhead(reward_path: Path, steps: int, rounds: int) -> dict[str, Any]:
    """PPO env steps/s on the true reward and with the learned-reward wrapper, side by side, in this process."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from ddt_lightning.policy.config import load_policy_config
    from ddt_lightning.policy.training import policy_env_maker
    from ddt_lightning.reward import LearnedRewardVecEnvWrapper, load_reward

    torch.set_num_threads(1)
    config = load_policy_config(ROOT / POLICY_CONFIG)
    reward = load_reward(reward_path)
    make_env = policy_env_maker(config, reward)

    def steps_per_s(variant: str, seed: int) -> float:
        venv = VecMonitor(DummyVecEnv([make_env] * config.n_envs))
        if variant != "true":
            venv = LearnedRewardVecEnvWrapper(venv, reward, hard=variant == "hard")
        model = PPO(env=venv, seed=seed, verbose=0, **config.ppo_arguments())
        model.set_logger(Logger(folder=None, output_formats=[]))  # no sink: time PPO and the env, not logging
        started = time.perf_counter()
        model.learn(total_timesteps=steps)
        rate = model.num_timesteps / (time.perf_counter() - started)
        venv.close()
        return rate

    variants = ["true", "soft", "hard"]
    rates: dict[str, list[float]] = {variant: [] for variant in variants}
    for round_index in range(rounds):
        order = variants if round_index % 2 == 0 else variants[::-1]
        for variant in order:
            rates[variant].append(steps_per_s(variant, round_index))
    ratios = {variant: statistics.median(r / t for r, t in zip(rates[variant], rates["true"]))
              for variant in ("soft", "hard")}
    return {"steps_per_run": steps, "rounds": rounds,
            "env_steps_per_s_median": {variant: statistics.median(values) for variant, values in rates.items()},
            "env_steps_per_s": rates, "ratio_to_true_median": ratios}


def targets(section: dict[str, Any]) -> dict[str, bool | None]:
    """Which of the issue's targets the measured numbers meet (``None``: not measured)."""
    result: dict[str, bool | None] = {}
    standard = (section.get("standard") or {}).get("aggregates") or {}
    for variant in ("soft", "hard"):
        row = standard.get(variant)
        result[f"standard_{variant}_iqm_ge_190"] = None if row is None else row["iqm"] >= TARGETS["standard_iqm"]
    side = (section.get("side") or {}).get("aggregates") or {}
    true_iqm = (side.get("true") or {}).get("iqm")
    result["side_true_iqm_ge_150"] = None if true_iqm is None else true_iqm >= TARGETS["side_true_iqm"]
    for variant in ("soft", "hard"):
        row = side.get(variant)
        result[f"side_{variant}_iqm_le_0.3_true"] = None if row is None or true_iqm is None else \
            row["iqm"] <= TARGETS["side_learned_over_true"] * true_iqm
    seconds = (section.get("standard") or {}).get("seconds")
    result["standard_call_lt_30_min"] = None if seconds is None else seconds < TARGETS["call_seconds"]
    ratios = (section.get("overhead") or {}).get("ratio_to_true_median") or {}
    for variant, ratio in ratios.items():
        result[f"overhead_{variant}_ge_0.85"] = ratio >= TARGETS["overhead_ratio"]
    return result


def main(argv: list[str] | None = None) -> int:
    """Fit (unless given the checkpoints), run both calls and the overhead, merge the section into the results."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reward-ckpt", help="the tree reward (default: fit configs/cartpole.yaml)")
    parser.add_argument("--mlp-ckpt", help="the MLP reward (default: fit configs/cartpole_mlp.yaml)")
    parser.add_argument("--variants", default="true,soft,hard,mlp", help="the standard-start call's variants")
    parser.add_argument("--side-variants", default="true,soft,hard", help="the side-start call's variants")
    parser.add_argument("--seeds", type=int, default=None, help="--seeds of both calls (default: the config's)")
    parser.add_argument("--timesteps", type=int, default=None, help="--timesteps of both calls (default: config's)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--overhead-steps", type=int, default=2048, help="PPO env steps per overhead run")
    parser.add_argument("--overhead-rounds", type=int, default=5)
    parser.add_argument("--skip", nargs="*", default=[], choices=["standard", "side", "overhead"])
    parser.add_argument("--fit-args", default="", help="extra `fit` arguments for the rewards it fits (quoted)")
    parser.add_argument("--workdir", help="working folder (default: a fresh temporary one)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    variants, side_variants = args.variants.split(","), args.side_variants.split(",")
    flags = ["--workers", str(args.workers)]
    flags += ["--seeds", str(args.seeds)] if args.seeds is not None else []
    flags += ["--timesteps", str(args.timesteps)] if args.timesteps is not None else []
    with tempfile.TemporaryDirectory(prefix="policy-cartpole-") as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        fit_extra = shlex.split(args.fit_args)
        reward = Path(args.reward_ckpt).resolve() if args.reward_ckpt else \
            fit_reward("configs/cartpole.yaml", workdir, fit_extra)
        mlp = None
        if "mlp" in variants + side_variants:
            mlp = Path(args.mlp_ckpt).resolve() if args.mlp_ckpt else \
                fit_reward("configs/cartpole_mlp.yaml", workdir, fit_extra)
        section: dict[str, Any] = {"reward_checkpoint": str(reward), "mlp_checkpoint": None if mlp is None else
                                   str(mlp), "fitted_here": not args.reward_ckpt}
        if "standard" not in args.skip:
            section["standard"] = policy_call(workdir, reward, mlp, variants, flags, "standard")
        if "side" not in args.skip:
            section["side"] = policy_call(workdir, reward, mlp, side_variants, [*flags, "--start", "side"], "side")
        if "overhead" not in args.skip:
            section["overhead"] = overhead(reward, args.overhead_steps, args.overhead_rounds)
    section["targets"] = targets(section)
    path = write_section("policy_cartpole", section, command_line("benchmarks.policy_cartpole", argv), args.results)
    for name in ("standard", "side"):
        if name in section:
            rows = section[name]["aggregates"]
            print(f"{name}: {section[name]['seconds']:.0f} s; " + "; ".join(
                f"{variant} {row['iqm']:.1f} [{row['ci_low']:.1f}, {row['ci_high']:.1f}]" for variant, row in
                rows.items()))
    if "overhead" in section:
        print(f"overhead: {section['overhead']['env_steps_per_s_median']}, ratios "
              f"{section['overhead']['ratio_to_true_median']}")
    print(f"targets: {section['targets']}")
    print(f"wrote section policy_cartpole of {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
