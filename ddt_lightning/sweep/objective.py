"""One trial: sample the search space, then run an ordinary ``fit`` through the CLI with those overrides.

With several objectives the trial also measures its best checkpoint after the fit: the effective tree's internal
nodes (on the training states) and the EPIC distance to the true reward (on the test split).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import optuna
from lightning.pytorch import Callback, LightningModule, Trainer
from optuna.trial import TrialState
from optuna_integration import PyTorchLightningPruningCallback

from ddt_lightning.checks import ConfigError, require
from ddt_lightning.cli import cli_main
from ddt_lightning.diagnostics.alignment import alignment_report, headline_metrics
from ddt_lightning.diagnostics.callback import best_reward_net
from ddt_lightning.diagnostics.held_out import held_out_data
from ddt_lightning.entry import find_config_error
from ddt_lightning.sweep.config import EFFECTIVE_NODES, Objective, SweepConfig
from ddt_lightning.sweep.runs import CHILD_RUN_ATTR, create_child_run, finish_child_run
from ddt_lightning.sweep.space import corner_values, override_args
from ddt_lightning.sweep.trials import EPIC_ATTR, TIE_BREAK_ATTR
from ddt_lightning.tree import SoftDecisionTree


class EpochMetrics(Callback):
    """Keep each validation epoch's objective and tie-break values, so a trial scores its best epoch."""

    def __init__(self, objective: Objective) -> None:
        self.objective = objective
        self.history: list[tuple[float, float | None]] = []

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Record this epoch's values (not the sanity check's)."""
        if trainer.sanity_checking:
            return
        metrics = trainer.callback_metrics
        if self.objective.metric in metrics:
            tie = metrics.get(self.objective.tie_break_metric) if self.objective.tie_break_metric else None
            self.history.append((float(metrics[self.objective.metric]), None if tie is None else float(tie)))

    def best(self) -> tuple[float, float | None]:
        """The best epoch's ``(objective, tie-break)``, ranked by :meth:`Objective.rank_key`; the earliest on a tie."""
        require(len(self.history) > 0, "objective.metric", "a metric the fit logs every validation epoch",
                self.objective.metric)
        return min(self.history, key=lambda epoch: self.objective.rank_key(*epoch))


def trial_settings_args(sweep: SweepConfig, params: dict[str, Any]) -> list[str]:
    """A trial's settings on the command line: base configs, fixed overrides, sampled values."""
    return [*(f"--config={path}" for path in sweep.base_configs), *override_args(sweep.overrides),
            *override_args(params)]


def trial_fit_args(sweep: SweepConfig, params: dict[str, Any], run_id: str) -> list[str]:
    """The ``fit`` command line of a trial: its settings (:func:`trial_settings_args`) and its MLflow run."""
    return [
        "fit",
        *trial_settings_args(sweep, params),
        f"--trainer.logger.init_args.experiment_name={sweep.experiment_name}",
        f"--trainer.logger.init_args.run_id={run_id}",
        "--trainer.enable_progress_bar=false",
    ]


def check_trial_settings(sweep: SweepConfig) -> None:
    """Build, without training or logging, the model, data and trainer of trials at the search space's corners
    (:func:`corner_values`), so that a value the fit refuses stops the sweep in one line before any trial."""
    for corner in corner_values(sweep.space):
        args = [*trial_settings_args(sweep, corner), "--trainer.logger=false", "--trainer.enable_progress_bar=false"]
        try:
            cli_main(args, run=False)
        except Exception as error:
            found = find_config_error(error)  # jsonargparse wraps what a constructor raises
            if found is None:
                raise
            reason = str(found).rstrip(".")
            raise ConfigError(f"search_space must be settings the fit accepts but got {corner} ({reason}).") \
                from None


def best_checkpoint_measures(trainer: Trainer, model: LightningModule, need_tree: bool) -> dict[str, float]:
    """The best checkpoint's ``effective_nodes`` (a tree's only) and ``epic_distance`` (where the data has a true
    reward), from its alignment report on the trainer's data module."""
    net = best_reward_net(trainer, model)
    if need_tree:
        require(isinstance(net, SoftDecisionTree), f"objectives metric {EFFECTIVE_NODES!r}",
                "measured on a SoftDecisionTree reward net", type(net).__name__)
    metrics = headline_metrics(alignment_report(net, held_out_data(trainer.datamodule)))
    named = {EFFECTIVE_NODES: "test/effective_nodes", EPIC_ATTR: "test/epic_distance"}
    return {name: metrics[metric] for name, metric in named.items() if metric in metrics}


@contextlib.contextmanager
def child_run_ended_on_error(sweep: SweepConfig, run_id: str) -> Iterator[None]:
    """End the trial's child run KILLED (pruned, or Ctrl-C) or FAILED (any other error) when the block raises."""
    try:
        yield
    except optuna.TrialPruned:
        finish_child_run(sweep, run_id, TrialState.PRUNED, None)
        raise
    except KeyboardInterrupt:
        finish_child_run(sweep, run_id, TrialState.FAIL, None, status="KILLED")
        raise
    except BaseException:
        finish_child_run(sweep, run_id, TrialState.FAIL, None)
        raise


def _run_multi_objective(trial: optuna.Trial, sweep: SweepConfig, params: dict[str, Any], run_id: str
                         ) -> list[float]:
    # No pruning callback: Optuna cannot prune a multi-objective study (trial.report raises there).
    epochs = {objective.metric: EpochMetrics(objective) for objective in sweep.objectives
              if objective.metric != EFFECTIVE_NODES}
    with child_run_ended_on_error(sweep, run_id):
        cli = cli_main(trial_fit_args(sweep, params, run_id), trainer_defaults={"callbacks": list(epochs.values())})
        measured = {metric: recorder.best()[0] for metric, recorder in epochs.items()}
        need_tree = EFFECTIVE_NODES in [objective.metric for objective in sweep.objectives]
        measured.update(best_checkpoint_measures(cli.trainer, cli.model, need_tree))
    if EPIC_ATTR in measured:
        trial.set_user_attr(EPIC_ATTR, measured[EPIC_ATTR])
    values = [measured[objective.metric] for objective in sweep.objectives]
    logged = {f"sweep/{objective.metric}": value for objective, value in zip(sweep.objectives, values)}
    if EPIC_ATTR in measured:
        logged[f"sweep/{EPIC_ATTR}"] = measured[EPIC_ATTR]
    finish_child_run(sweep, run_id, TrialState.COMPLETE, None, logged)
    return values


def run_trial(trial: optuna.Trial, sweep: SweepConfig, parent_run_id: str) -> float | list[float]:
    """Fit one trial, logged to its own child run: its objective value, or one value per objective of several;
    raise :class:`optuna.TrialPruned` when pruned (one objective only)."""
    params = {param.key: param.suggest(trial) for param in sweep.space}
    run_id = create_child_run(sweep, parent_run_id, trial, params)
    trial.set_user_attr(CHILD_RUN_ATTR, run_id)
    if sweep.objectives:
        return _run_multi_objective(trial, sweep, params, run_id)
    epochs = EpochMetrics(sweep.objective)
    # The recorder goes first so the epoch that prunes a trial is still recorded.
    callbacks = [epochs, PyTorchLightningPruningCallback(trial, monitor=sweep.objective.metric)]
    with child_run_ended_on_error(sweep, run_id):
        cli_main(trial_fit_args(sweep, params, run_id), trainer_defaults={"callbacks": callbacks})
        value, tie = epochs.best()
    if tie is not None:
        trial.set_user_attr(TIE_BREAK_ATTR, tie)
    finish_child_run(sweep, run_id, TrialState.COMPLETE, value)
    return value
