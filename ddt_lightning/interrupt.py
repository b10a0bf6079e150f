"""Ctrl-C during a run: stop at the next batch boundary, so the tracking store is never left mid-write."""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import Callback


class DeferredInterrupt(Callback):
    """Turn a Ctrl-C (SIGINT) into a ``KeyboardInterrupt`` raised between batches, not wherever the signal lands.

    Python raises ``KeyboardInterrupt`` in whatever code runs when the signal arrives. Inside an MLflow write to a
    local SQLite store that leaves the write's transaction open, and the store stays locked for the rest of the
    process, so the run could not be closed as KILLED. With this callback the signal only sets a flag; the
    interrupt is raised at the next batch start or end (or at teardown), where Lightning's own handling closes
    the run. A second Ctrl-C before that interrupts at once.

    Installed only in the main thread and only while Python's default handler is in place, so a handler of the
    user's own (or a SIGINT ignored by the shell) is kept.
    """

    def __init__(self) -> None:
        super().__init__()
        self.pending = False
        self._previous: Any = None
        self._installed = False

    def _on_sigint(self, signum: int, frame: FrameType | None) -> None:
        if self.pending:
            raise KeyboardInterrupt
        self.pending = True

    def _raise_if_pending(self) -> None:
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Take over SIGINT for the run."""
        if threading.current_thread() is not threading.main_thread() or self._installed:
            return
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
            self._installed = True

    def teardown(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Give SIGINT back; a Ctrl-C that came after the last batch interrupts here."""
        if self._installed and signal.getsignal(signal.SIGINT) == self._on_sigint:
            signal.signal(signal.SIGINT, self._previous)
        self._installed = False
        self._raise_if_pending()

    def on_train_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a training batch."""
        self._raise_if_pending()

    def on_train_batch_end(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt after a training batch."""
        self._raise_if_pending()

    def on_validation_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a validation batch."""
        self._raise_if_pending()

    def on_test_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a test batch."""
        self._raise_if_pending()

    def on_predict_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a prediction batch."""
        self._raise_if_pending()

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        """Give SIGINT back when the run ends in an exception, unless Lightning has set its own shutdown handler."""
        # On a KeyboardInterrupt Lightning ignores further Ctrl-Cs while it shuts down; keep that.
        if self._installed and signal.getsignal(signal.SIGINT) == self._on_sigint:
            signal.signal(signal.SIGINT, self._previous)
        self._installed = False
        self.pending = False
