"""Lightning's ModelCheckpoint, with ``last.ckpt`` written after every validation, so a resume redoes no epoch."""

from __future__ import annotations

import os
from weakref import proxy

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint as _LightningModelCheckpoint
from lightning.pytorch.trainer.states import TrainerFn


class ModelCheckpoint(_LightningModelCheckpoint):
    """Lightning's ``ModelCheckpoint``; with ``save_last: true``, ``last.ckpt`` holds the end of every validated epoch.

    Lightning writes ``last.ckpt`` only when it saves a top-k checkpoint in the same step (its documented
    ``save_last``), so with a ``monitor`` that stops improving, ``last.ckpt`` stays at the best epoch, and
    ``--ckpt_path last`` trained every epoch after it again, logging their metrics twice. Here it is written at the
    end of each validation too. Every other setting is Lightning's.
    """

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Lightning's saves, then ``last.ckpt`` (when ``save_last`` is true) at the end of a fit's validation."""
        super().on_validation_end(trainer, pl_module)
        # The cases Lightning skips as well: the sanity check, a fast_dev_run, validate or test on their own.
        if self.save_last is not True or trainer.sanity_checking or trainer.fast_dev_run or \
                trainer.state.fn != TrainerFn.FITTING or self.dirpath is None:
            return
        path = os.path.join(self.dirpath, self.CHECKPOINT_NAME_LAST + self.FILE_EXTENSION)
        self.last_model_path = path  # before the save, so the checkpoint's own state names it
        trainer.save_checkpoint(path, self.save_weights_only)  # every rank calls it; rank zero writes
        if trainer.is_global_zero:
            # As Lightning's own saves do: a logger with log_model "all" uploads each checkpoint when told of it.
            for logger in trainer.loggers:
                logger.after_save_checkpoint(proxy(self))
