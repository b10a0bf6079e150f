"""A ``method: planning`` call (the MNIST gridworld): exact planning on the learned reward, no RL.

Over ``grids`` seeded grids of the reward's own gridworld, filled with MNIST test images, plan by finite-horizon
value iteration on the learned soft reward (and the hard one beside it), then score the plans by the true digit
reward: % of the optimal true value per grid, and the random policy's as the floor.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from ddt_lightning.checks import require
from ddt_lightning.policy.config import PlanningConfig
from ddt_lightning.policy.results import format_table
from ddt_lightning.policy.runs import create_parent, experiment_name, log_results, reward_tags
from ddt_lightning.tracking import close_run, tracking_client
from ddt_lightning.reward import LearnedReward


def planning_settings(config: PlanningConfig, horizon: int) -> dict[str, Any]:
    """The call's settings, for the parent run."""
    return {"method": config.method, "grids": config.grids, "seed": config.seed, "horizon": horizon,
            "variants": list(config.variants)}


def planning_table(summary: dict[str, float], values: dict[str, np.ndarray]) -> str:
    """Per policy: mean % of the optimal true value over grids, and the mean true value from the start cell."""
    rows = [["optimal", "100.0", f"{values['optimal'].mean():.2f}"]]
    for name in ("soft", "hard", "random"):
        if f"pct_optimal/{name}" in summary:
            rows.append([name, f"{summary[f'pct_optimal/{name}']:.1f}", f"{values[name].mean():.2f}"])
    return format_table(["policy", "% of optimal", "true value"], rows)


def run_planning(config: PlanningConfig, reward: LearnedReward, tracking_uri: str, resume: str | None) -> int:
    """Plan on the reward's soft (and hard) reading over the config's grids; print and log the scores."""
    from ddt_lightning.policy.figures import percent_optimal_histogram
    from ddt_lightning.policy.planning import ENV_SETTINGS, plan_on_learned_reward

    started = time.perf_counter()
    require(resume is None, "--resume", "left out with a planning config (planning has no runs to resume)", resume)
    hard = "hard" in config.variants
    require(not hard or reward.net.has_hard_reward, "variants",
            f"['soft'] for a {type(reward.net).__name__}, which has no hard reward", list(config.variants))
    data = reward.data_module()
    # The gridworld the reward's data were rolled out in, at the config's horizon when it sets one.
    env_settings = {key: getattr(data, key) for key in ENV_SETTINGS}
    horizon = env_settings["max_steps"] = config.horizon or data.max_steps
    result = plan_on_learned_reward(
        lambda observations: reward(observations),
        (lambda observations: reward(observations, hard=True)) if hard else None,
        num_grids=config.grids, seed=config.seed, **env_settings)
    summary = result.summary()
    values = {"optimal": result.optimal, "soft": result.soft, "random": result.random}
    if result.hard is not None:
        values["hard"] = result.hard
    percent = {name: result.percent(value) for name, value in values.items() if name != "optimal"}

    client = tracking_client(tracking_uri)
    settings = planning_settings(config, horizon)
    parent = create_parent(tracking_uri, experiment_name(config.tracking.experiment, client, reward.run_id),
                           settings, reward_tags(reward.run_id, reward.source, None),
                           {key: ",".join(value) if isinstance(value, list) else value
                            for key, value in settings.items()}, Path(config.path).read_text())
    try:
        finite = {name: values[np.isfinite(values)] for name, values in percent.items()}
        figure = percent_optimal_histogram(finite["soft"], finite.get("hard"))
        # JSON has no NaN: a grid whose optimal value is not positive has no % of optimal (null).
        per_grid = {key: [value if np.isfinite(value) else None for value in column]
                    for key, column in result.per_grid().items()}
        results = {"parent_run_id": parent.run_id,
                   "reward": {"checkpoint": reward.source, "run_id": reward.run_id},
                   "settings": settings, "summary": summary, "per_grid": per_grid}
        seconds = time.perf_counter() - started
        metrics = {key: value for key, value in summary.items() if key.startswith("pct_optimal/")}
        metrics.update({f"true_value/{name}": float(value.mean()) for name, value in values.items()})
        metrics.update({"time/plan_seconds": result.seconds, "time/call_seconds": seconds})
        log_results(parent, results, metrics, {"pct_optimal_histogram": figure})
    except BaseException:
        close_run(client, parent.run_id, "FAILED")
        raise
    close_run(client, parent.run_id, "FINISHED")
    print(planning_table(summary, values))
    print(f"{config.grids} grids, horizon {horizon}: planned in {result.seconds:.1f} s, call {seconds:.1f} s; "
          f"parent run {parent.run_id} (experiment {parent.experiment})")
    return 0

