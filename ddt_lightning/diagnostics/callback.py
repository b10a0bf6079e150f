"""A Lightning callback that writes and logs the diagnostics of the best reward net at the end of every ``fit``."""

from __future__ import annotations

import copy
import tempfile
import warnings
from pathlib import Path

import lightning.pytorch as pl
from lightning.pytorch.loggers import MLFlowLogger
from lightning.pytorch.utilities import rank_zero_info
from mlflow.tracking import MlflowClient

from ddt_lightning.checkpoints import load_checkpoint, reward_net_from_checkpoint
from ddt_lightning.diagnostics.node_maps import require_map_features
from ddt_lightning.diagnostics.outputs import Diagnostics, write_diagnostics
from ddt_lightning.reward_nets import RewardNet


def best_reward_net(trainer: pl.Trainer, pl_module: pl.LightningModule) -> RewardNet:
    """The best checkpoint's reward net, on the CPU (a copy of the module's final one without a checkpoint)."""
    checkpoint = trainer.checkpoint_callback
    path = getattr(checkpoint, "best_model_path", "") if checkpoint is not None else ""
    if path and Path(path).is_file():
        return reward_net_from_checkpoint(load_checkpoint(path), path)
    return copy.deepcopy(pl_module.reward_net).cpu()


def log_diagnostics(
    experiment: MlflowClient, run_id: str, folder: Path, diagnostics: Diagnostics, step: int = 0
) -> None:
    """Upload the written files as run artifacts (same folders) and the headline numbers as metrics."""
    experiment.log_artifacts(run_id, str(folder))
    for key, value in diagnostics.metrics.items():
        experiment.log_metric(run_id, key, value, step=step)


class WriteDiagnostics(pl.Callback):
    """At the end of ``fit``, write figures, rules and the alignment report, and log them to the run.

    The tree described is the best checkpoint's (the one ``test`` reports), on the datamodule's
    test split.  With an MLflow logger the files become artifacts under ``figures/`` and
    ``alignment/`` (plus ``tree.txt`` and ``tree.json``) and the headline numbers ``test/*``
    metrics; with another logger only the metrics are logged.

    Args:
        out_dir: also keep the files in this folder (default: only in the run).
        map_features: the two input features of the 2-D routing and reward maps.
    """

    def __init__(self, out_dir: str | None = None, map_features: tuple[int, int] = (0, 1)) -> None:
        super().__init__()
        self.out_dir = out_dir
        self.map_features = tuple(map_features)
        self.diagnostics: Diagnostics | None = None

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Check ``map_features`` against the data's feature count before training rather than after it."""
        input_dim = getattr(trainer.datamodule, "input_dim", None)
        if stage == "fit" and isinstance(input_dim, int):
            require_map_features(self.map_features, input_dim)

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Write and log the diagnostics once, on the main process."""
        datamodule = trainer.datamodule
        if not trainer.is_global_zero or datamodule is None or not hasattr(datamodule, "split_pairs"):
            if datamodule is None:
                warnings.warn("WriteDiagnostics needs a PreferenceDataModule; no diagnostics written.", stacklevel=1)
            return
        reward_net = best_reward_net(trainer, pl_module)
        with tempfile.TemporaryDirectory() as scratch:
            folder = Path(self.out_dir) if self.out_dir else Path(scratch)
            self.diagnostics = write_diagnostics(reward_net, datamodule, folder, self.map_features)
            for note in self.diagnostics.notes:  # a skipped diagnostic is said on the console, as explain says it
                rank_zero_info(note)
            logger = trainer.logger
            if isinstance(logger, MLFlowLogger):
                log_diagnostics(logger.experiment, logger.run_id, folder, self.diagnostics, trainer.global_step)
            elif logger is not None:
                logger.log_metrics(self.diagnostics.metrics, step=trainer.global_step)
