"""SB3 logger outputs: every number to an MLflow run with step = timesteps, and the learning curve in memory.

The MLflow side is checked against a recording client here (a store's own history is checked end to end in
test_policy_command.py).
"""

from __future__ import annotations

from stable_baselines3.common.logger import Logger

from ddt_lightning.policy.sb3_outputs import RETURN_KEY, MLflowOutputFormat, ReturnCurve


class RecordingClient:
    """Keeps what ``log_batch`` was given: ``(run_id, [(key, value, step)])`` per call."""

    def __init__(self) -> None:
        self.batches: list[tuple[str, list[tuple[str, float, int]]]] = []

    def log_batch(self, run_id: str, metrics=(), params=(), tags=()) -> None:
        self.batches.append((run_id, [(m.key, m.value, m.step) for m in metrics]))


def test_the_mlflow_output_logs_each_dump_at_its_timesteps_in_batches_and_skips_text_and_excluded_keys():
    client = RecordingClient()
    curve = ReturnCurve()
    logger = Logger(folder=None, output_formats=[MLflowOutputFormat(client, "run-1", flush_every=2), curve])
    for timesteps, value in ((256, 10.0), (512, 12.5), (768, 20.0)):
        logger.record("time/fps", 300)
        logger.record("train/note", "text")
        logger.record("train/private", 1.0, exclude="mlflow")
        if timesteps > 256:  # SB3 records the mean return only once an episode has ended
            logger.record(RETURN_KEY, value)
        logger.dump(step=timesteps)
    # Two dumps make one write; the third is written when the logger closes.
    assert [len(metrics) for _, metrics in client.batches] == [3]
    logger.close()
    assert [run_id for run_id, _ in client.batches] == ["run-1", "run-1"]
    logged = [metric for _, metrics in client.batches for metric in metrics]
    assert logged == [("time/fps", 300.0, 256), ("time/fps", 300.0, 512), (RETURN_KEY, 12.5, 512),
                      ("time/fps", 300.0, 768), (RETURN_KEY, 20.0, 768)]
    assert (curve.timesteps, curve.values) == ([512, 768], [12.5, 20.0])


def test_closing_with_nothing_buffered_writes_nothing():
    client = RecordingClient()
    MLflowOutputFormat(client, "run-1").close()
    assert client.batches == []
