"""The page's labeller for the online loop: it hands a round's pairs to the store a person answers through
``ddt-lightning label``, and waits until every pair has an answer."""

from __future__ import annotations

import time
from pathlib import Path

import torch

from ddt_lightning.checks import require_positive
from ddt_lightning.data.trajectories import TrajectorySet
from ddt_lightning.label.store import open_label_store
from ddt_lightning.online.labellers import Labeller
from ddt_lightning.online.queries import Queries


class StoreLabeller(Labeller):
    """Answers from people, through the labelling page: ``label`` adds the round's pairs to ``store`` and waits.

    A round can wait for hours, and the loop can be stopped meanwhile: asked again for the same pairs (a resumed
    round), this labeller finds them in the store and adds nothing. A pair's label is the mean over its labellers'
    answers; a pair only skipped is NaN (left out).

    Args:
        store: the SQLite store ``ddt-lightning label --store`` (or ``--online-run``) serves.
        poll_seconds: how often the store is read while waiting.
    """

    def __init__(self, store: str = "labels/online.sqlite", poll_seconds: float = 2.0) -> None:
        require_positive(poll_seconds, "poll_seconds")
        if Path(store).exists():  # checked as the config is read, not rounds later; a missing one is made then
            open_label_store(store, "store")
        self.store, self.poll_seconds = store, poll_seconds

    def answer_hint(self, parent_run_id: str, tracking_uri: str) -> str:
        """The ``label --online-run`` command that serves this call's rounds."""
        from ddt_lightning.tracking import DEFAULT_TRACKING_URI

        flag = "" if tracking_uri == DEFAULT_TRACKING_URI else f" --tracking-uri {tracking_uri}"
        return (f"each round waits for answers in {self.store}; to give them, run: ddt-lightning label "
                f"--online-run {parent_run_id}{flag}")

    def label(self, trajectories: TrajectorySet, queries: Queries) -> torch.Tensor:
        """Put the pairs in the store (once), then wait until each has an answer; returns their labels."""
        store = open_label_store(self.store, "store")
        store.require_pool(trajectories)  # before matching pairs: another run's could share their indices
        stored = {(pair.sides[0][:2], pair.sides[1][:2]): pair.id for pair in store.pairs()}
        keys = [((t0, s0), (t1, s1)) for (t0, t1), (s0, s1) in zip(queries.trajectory.tolist(),
                                                                   queries.start.tolist())]
        if all(key in stored for key in keys):
            ids = [stored[key] for key in keys]  # a resumed round: the same pairs, asked again
        else:
            ids = store.add_pairs(trajectories, queries.trajectory, queries.start, queries.length)
        while (labels := store.batch_labels(ids)) is None:
            self.check_interrupt()  # a round can wait for hours: one Ctrl-C must stop it
            time.sleep(self.poll_seconds)
        return torch.tensor(labels, dtype=torch.float32)
