"""SB3 logger outputs: every logged number to an MLflow run (step = timesteps), and the learning curve in memory.

SB3's :class:`~stable_baselines3.common.logger.Logger` takes its sinks as plug-ins; these are two more, beside
its console and CSV ones. PPO dumps its values once per rollout with ``step = num_timesteps``.
"""

from __future__ import annotations

import math
import time
from numbers import Real
from typing import Any

from mlflow.entities import Metric
from mlflow.tracking import MlflowClient
from stable_baselines3.common.logger import KVWriter

from ddt_lightning.tracking import retry_locked

# SB3's name for the mean return of the last episodes (its Monitor's "r"): below the learned-reward wrapper, the
# true return.
RETURN_KEY = "rollout/ep_rew_mean"
# MLflow's limit of metrics in one log_batch call.
BATCH_LIMIT = 1000

class MLflowOutputFormat(KVWriter):
    """Log every finite number SB3 dumps to one MLflow run, with ``step`` = the timesteps so far.

    Values are buffered and written ``flush_every`` dumps at a time in one ``log_batch`` call (and at
    :meth:`close`): with several worker processes on one SQLite store each write holds the store's lock, so a
    few large writes keep the others waiting less than one write per rollout would. Keys excluded for
    ``"mlflow"`` (SB3's ``exclude``) are skipped.
    """

    def __init__(self, client: MlflowClient, run_id: str, flush_every: int = 25) -> None:
        self.client, self.run_id, self.flush_every = client, run_id, flush_every
        self.pending: list[Metric] = []
        self.dumps = 0

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        """Buffer this dump's numbers at ``step``; write the buffer every ``flush_every`` dumps."""
        timestamp = int(time.time() * 1000)
        for key, value in key_values.items():
            excluded = key_excluded.get(key) or ()
            if "mlflow" in excluded or isinstance(value, bool) or not isinstance(value, Real):
                continue
            if math.isfinite(float(value)):
                self.pending.append(Metric(key, float(value), timestamp, int(step)))
        self.dumps += 1
        if self.dumps % self.flush_every == 0:
            self.flush()

    def flush(self) -> None:
        """Write the buffered values."""
        while self.pending:
            batch, self.pending = self.pending[:BATCH_LIMIT], self.pending[BATCH_LIMIT:]
            retry_locked(lambda batch=batch: self.client.log_batch(self.run_id, metrics=batch))

    def close(self) -> None:
        """Write what is left."""
        self.flush()


class ReturnCurve(KVWriter):
    """The learning curve: ``(timesteps, value of key)`` at each dump that has the key (SB3 logs it once an episode
    has ended)."""

    def __init__(self, key: str = RETURN_KEY) -> None:
        self.key = key
        self.timesteps: list[int] = []
        self.values: list[float] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        """Keep this dump's value of the key."""
        if self.key in key_values:
            self.timesteps.append(int(step))
            self.values.append(float(key_values[self.key]))

    def close(self) -> None:
        """Nothing to release."""
