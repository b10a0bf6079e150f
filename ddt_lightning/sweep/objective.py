"""One trial: sample the search space, then run an ordinary ``fit`` through the CLI with those overrides."""

from __future__ import annotations

from typing import Any

import optuna
from lightning.pytorch import Callback, LightningModule, Trainer
from optuna.trial import TrialState
from optuna_integration import PyTorchLightningPruningCallback

from ddt_lightning.checks import require
from ddt_lightning.cli import cli_main
from ddt_lightning.sweep.config import Objective, SweepConfig
from ddt_lightning.sweep.runs import CHILD_RUN_ATTR, create_child_run, finish_child_run
from ddt_lightning.sweep.space import override_args
from ddt_lightning.sweep.trials import TIE_BREAK_ATTR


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


def trial_fit_args(sweep: SweepConfig, params: dict[str, Any], run_id: str) -> list[str]:
    """The ``fit`` command line of a trial: base configs, fixed overrides, sampled values, its MLflow run."""
    return [
        "fit",
        *(f"--config={path}" for path in sweep.base_configs),
        *override_args(sweep.overrides),
        *override_args(params),
        f"--trainer.logger.init_args.experiment_name={sweep.experiment_name}",
        f"--trainer.logger.init_args.run_id={run_id}",
        "--trainer.enable_progress_bar=false",
    ]


def run_trial(trial: optuna.Trial, sweep: SweepConfig, parent_run_id: str) -> float:
    """Fit one trial, logged to its own child run; raise :class:`optuna.TrialPruned` when pruned."""
    params = {param.key: param.suggest(trial) for param in sweep.space}
    run_id = create_child_run(sweep, parent_run_id, trial, params)
    trial.set_user_attr(CHILD_RUN_ATTR, run_id)
    epochs = EpochMetrics(sweep.objective)
    # The recorder goes first so the epoch that prunes a trial is still recorded.
    callbacks = [epochs, PyTorchLightningPruningCallback(trial, monitor=sweep.objective.metric)]
    try:
        cli_main(trial_fit_args(sweep, params, run_id), trainer_defaults={"callbacks": callbacks})
        value, tie = epochs.best()
    except optuna.TrialPruned:
        finish_child_run(sweep, run_id, TrialState.PRUNED, None)
        raise
    except BaseException:
        finish_child_run(sweep, run_id, TrialState.FAIL, None)
        raise
    if tie is not None:
        trial.set_user_attr(TIE_BREAK_ATTR, tie)
    finish_child_run(sweep, run_id, TrialState.COMPLETE, value)
    return value
