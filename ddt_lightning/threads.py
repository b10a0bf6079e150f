"""A callback that sets torch's CPU thread count for a run, so the choice lives in the config."""

from __future__ import annotations

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback

from ddt_lightning.checks import require_int_at_least


class TorchThreads(Callback):
    """Run with ``num_threads`` intra-op CPU threads, restoring the previous count at teardown.

    Small models (CartPole: a few thousand states per batch) run fastest on one thread: every
    multi-threaded op waits at a barrier for its other threads, which on a shared or 2-core machine
    can cost a scheduler time slice per op (see docs/performance.md).
    """

    def __init__(self, num_threads: int = 1) -> None:
        super().__init__()
        require_int_at_least(num_threads, "num_threads", 1)
        self.num_threads = num_threads
        self._previous: int | None = None

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Switch to ``num_threads`` threads."""
        if self._previous is None:
            self._previous = torch.get_num_threads()
        torch.set_num_threads(self.num_threads)

    def teardown(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Restore the thread count from before :meth:`setup`."""
        if self._previous is not None:
            torch.set_num_threads(self._previous)
            self._previous = None
