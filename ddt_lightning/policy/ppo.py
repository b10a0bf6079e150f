"""A ``method: ppo`` call: the parent run, the random floor, every (variant, seed) run, the aggregates, the table,
the figures and, from the side start, the misalignment check."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ddt_lightning.policy.config import PPOConfig
from ddt_lightning.policy.console import Progress, run_line
from ddt_lightning.policy.evaluation import Evaluation, StateBox, training_box
from ddt_lightning.interrupt import DeferredInterrupt
from ddt_lightning.policy.launcher import run_jobs
from ddt_lightning.policy.results import RunResult, aggregate, aggregate_metrics, soft_beats_hard, summary_table
from ddt_lightning.policy.runs import (
    Parent, close_run, create_parent, experiment_name, finished_results, log_results, resume_parent, reward_tags,
    run_under_parent,
)
from ddt_lightning.policy.training import RunJob, evaluate_random
from ddt_lightning.reward import LearnedReward

MISALIGNMENT_ARTIFACT = "policy/misalignment.md"


def call_settings(config: PPOConfig, reward: LearnedReward) -> dict[str, Any]:
    """What decides every run's result: a resumed parent must have been made with the same."""
    return {"env_id": reward.env_id, **config.run_settings()}


def parent_params(config: PPOConfig, reward: LearnedReward) -> dict[str, Any]:
    """The parent run's params: the call's main settings."""
    return {"method": config.method, "env_id": reward.env_id, "variants": ",".join(config.variants),
            "seeds": config.seeds, "timesteps": config.timesteps, "start": config.start, "horizon": config.horizon,
            "eval_episodes": config.eval.episodes, "eval_seed": config.eval.seed, "n_envs": config.n_envs}


def child_params(config: PPOConfig) -> dict[str, Any]:
    """A child run's params beside its variant and seed: the PPO settings."""
    return {"timesteps": config.timesteps, "horizon": config.horizon, "start": config.start,
            "n_envs": config.n_envs, **{f"ppo.{key}": value for key, value in config.ppo.items()}}


def open_parent(config: PPOConfig, reward: LearnedReward, mlp: LearnedReward | None, tracking_uri: str,
                resume: str | None) -> Parent:
    """A new parent run, or the one to resume once it is checked to match this call."""
    from ddt_lightning.tracking import tracking_client

    tags = reward_tags(reward.run_id, reward.source, None if mlp is None else mlp.source)
    settings = call_settings(config, reward)
    if resume is not None:
        planned = {(variant, seed) for variant in config.variants for seed in config.training_seeds}
        return resume_parent(tracking_uri, resume, settings, tags, planned, config.tracking.experiment)
    experiment = experiment_name(config.tracking.experiment, tracking_client(tracking_uri), reward.run_id)
    return create_parent(tracking_uri, experiment, settings, tags, parent_params(config, reward),
                         Path(config.path).read_text())


def curves(results: list[RunResult]) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Per variant, each seed's learning curve (timesteps, true return), for the figure."""
    found: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for result in results:
        if result.timesteps:
            found.setdefault(result.variant, []).append((np.asarray(result.timesteps), np.asarray(result.true_returns)))
    return found


def figures(results: list[RunResult], aggregates: dict) -> dict[str, Any]:
    """The parent's figures: learning curves and the final IQM per variant."""
    from ddt_lightning.policy.figures import final_iqm_figure, learning_curves_figure

    drawn = {"final_iqm": final_iqm_figure({name: (row.iqm, row.ci_low, row.ci_high)
                                            for name, row in aggregates.items()})}
    found = curves(results)
    if found:
        drawn["learning_curves"] = learning_curves_figure(found, metric="true return (rollout/ep_rew_mean)")
    return drawn


def run_ppo(config: PPOConfig, reward: LearnedReward, mlp: LearnedReward | None, tracking_uri: str,
            resume: str | None, verbose: bool = False, imports: tuple[str, ...] = ()) -> int:
    """Run the call: every (variant, seed) not yet FINISHED under the parent, then aggregate, print and log;
    ``imports`` are imported again in each worker process (``--import``)."""
    boxes = {"tree": training_box(reward.data_module())}
    sources = {"tree": reward.source}
    if mlp is not None:
        boxes["mlp"], sources["mlp"] = training_box(mlp.data_module()), mlp.source
    parent = open_parent(config, reward, mlp, tracking_uri, resume)
    return run_under_parent(
        parent, lambda interrupt: _run_under(parent, config, reward, mlp, sources, boxes, verbose, imports, interrupt),
        f"interrupted: unfinished runs are marked KILLED; add --resume {parent.run_id} to the same command to finish "
        "them")


def _run_under(parent: Parent, config: PPOConfig, reward: LearnedReward, mlp: LearnedReward | None,
               sources: dict[str, str], boxes: dict[str, StateBox], verbose: bool, imports: tuple[str, ...],
               interrupt: DeferredInterrupt) -> int:
    planned = [(variant, seed) for variant in config.variants for seed in config.training_seeds]
    results = finished_results(parent)
    pending = [key for key in planned if key not in results]
    random = [evaluate_random(config, reward, boxes["tree"], seed) for seed in config.training_seeds]
    interrupt.check()
    progress = Progress(len(planned), len(planned) - len(pending))

    def on_result(result: RunResult) -> None:
        results[(result.variant, result.seed)] = result
        e = result.evaluation
        progress(run_line(result.variant, result.seed, e.true_return_mean, e.learned_return_mean,
                          e.out_of_range_share, result.seconds))

    with tempfile.TemporaryDirectory(prefix="ddt_lightning-policy-") as folder:
        def make_job(key: tuple[str, int], run_id: str) -> RunJob:
            return RunJob(key[0], key[1], config, sources, boxes, parent.tracking_uri, run_id, folder, verbose,
                          imports)

        try:
            run_jobs(parent, pending, make_job, lambda key: child_params(config), config.workers, interrupt,
                     on_result)
        finally:
            progress.close()
    interrupt.check()
    done = [results[key] for key in planned]
    report = summarise(parent, config, reward, mlp, done, random)
    print(report)
    close_run(parent.client, parent.run_id, "FINISHED")
    return 0


def summarise(parent: Parent, config: PPOConfig, reward: LearnedReward, mlp: LearnedReward | None,
              done: list[RunResult], random: list[Evaluation]) -> str:
    """Aggregate, log the parent's metrics, results and figures; return the console report."""
    by_variant = {variant: [r.evaluation for r in done if r.variant == variant] for variant in config.variants}
    aggregates = aggregate(by_variant, random)
    p_soft = soft_beats_hard(by_variant)
    results = {
        "parent_run_id": parent.run_id,
        # Absolute, as the parent's tag: the file named from any folder.
        "reward": {"checkpoint": str(Path(reward.source).resolve()), "run_id": reward.run_id,
                   "env_id": reward.env_id},
        "settings": call_settings(config, reward), "variants": list(config.variants),
        "seeds": list(config.training_seeds),
        "runs": [r.to_dict() for r in done],
        "random": [{"seed": seed, **e.to_dict()} for seed, e in zip(config.training_seeds, random)],
        "aggregates": {name: row.to_dict() for name, row in aggregates.items()},
        "p_soft_beats_hard": p_soft,
    }
    report = summary_table(aggregates, p_soft)
    texts = {}
    if config.start == "side":
        from ddt_lightning.policy.misalignment import (
            misalignment_console, misalignment_markdown, misalignment_sentence, reward_reliance,
        )

        reliances = {"tree": reward_reliance(reward)}
        if mlp is not None:
            reliances["mlp"] = reward_reliance(mlp)
        report += "\n\nmisalignment check:\n" + misalignment_console(reliances, aggregates, config.start)
        texts[MISALIGNMENT_ARTIFACT] = misalignment_markdown(reliances, aggregates, config.start)
        results["misalignment"] = {"sentence": misalignment_sentence(reliances["tree"], aggregates, config.start),
                                   "reliance": {"learned": reliances["tree"].learned, "true": reliances["tree"].true,
                                                "flags": reliances["tree"].flags}}
    log_results(parent, results, aggregate_metrics(aggregates, p_soft), figures(done, aggregates), texts)
    return f"{report}\nparent run {parent.run_id} (experiment {parent.experiment})"
