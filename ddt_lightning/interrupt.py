"""Ctrl-C during a run: raise it at a safe point (between batches, between env steps), never inside a store write.

Python raises ``KeyboardInterrupt`` in whatever code runs when SIGINT arrives. Inside an MLflow write to a local
SQLite store that leaves the write's transaction open, and the store stays locked for the rest of the process, so
the run could not be closed as KILLED. Here the signal only sets a flag, which the code checks where stopping is
safe.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.callbacks import Callback


class DeferredInterrupt:
    """Within the block, a Ctrl-C (SIGINT) sets a flag that :meth:`check` raises as ``KeyboardInterrupt``.

    Installed only in the main thread and only over Python's default handler, so a handler of the user's own (or a
    SIGINT the shell ignores) is kept. A second Ctrl-C before the check interrupts at once.
    """

    def __init__(self) -> None:
        self.pending = False
        self._previous: Any = None
        self._installed = False

    def _on_sigint(self, signum: int, frame: FrameType | None) -> None:
        if self.pending:
            raise KeyboardInterrupt
        self.pending = True

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a Ctrl-C came since the last check."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def install(self) -> None:
        """Take over SIGINT (where allowed: see the class)."""
        if self._installed or threading.current_thread() is not threading.main_thread():
            return
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
            self._installed = True

    def restore(self) -> None:
        """Give SIGINT back, unless a handler set since (Lightning's, ignoring Ctrl-C while it shuts down) replaced ours."""
        if self._installed and signal.getsignal(signal.SIGINT) == self._on_sigint:
            signal.signal(signal.SIGINT, self._previous)
        self._installed = False

    def __enter__(self) -> DeferredInterrupt:
        self.install()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.restore()


class InterruptSeen(Callback):
    """Records whether a run ended on Ctrl-C: Lightning turns the ``KeyboardInterrupt`` into ``sys.exit(1)``, which
    alone does not say why the run stopped."""

    def __init__(self) -> None:
        super().__init__()
        self.seen = False

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        """Note a ``KeyboardInterrupt``."""
        self.seen = self.seen or isinstance(exception, KeyboardInterrupt)


class InterruptBetweenBatches(Callback):
    """A Ctrl-C during fit, validate, test or predict is raised at the next batch start or end (or at teardown).

    Lightning's own handling then closes the run (KILLED, see :class:`~ddt_lightning.tracking.MLFlowLogger`).
    """

    def __init__(self) -> None:
        super().__init__()
        self.interrupt = DeferredInterrupt()

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Take over SIGINT for the run."""
        self.interrupt.install()

    def teardown(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Give SIGINT back; a Ctrl-C that came after the last batch interrupts here."""
        self.interrupt.restore()
        self.interrupt.check()

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        """Give SIGINT back when the run ends in an exception."""
        self.interrupt.restore()
        self.interrupt.pending = False

    def on_train_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a training batch."""
        self.interrupt.check()

    def on_train_batch_end(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt after a training batch."""
        self.interrupt.check()

    def on_validation_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a validation batch."""
        self.interrupt.check()

    def on_test_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a test batch."""
        self.interrupt.check()

    def on_predict_batch_start(self, *args: Any, **kwargs: Any) -> None:
        """Interrupt before a prediction batch."""
        self.interrupt.check()
