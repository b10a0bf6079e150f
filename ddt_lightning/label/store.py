"""The answers' store: one SQLite file in WAL mode holding the pool of trajectories, the pairs and every answer.

Each answer is committed before the next pair is served, so a killed server or a closed tab loses nothing that was
answered. A labeller's next pair is the first (by position) that they have neither answered nor skipped; skips are
stored, so a skipped pair is not shown again. One connection per call: the server's threads never share one.
"""

from __future__ import annotations

import io
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ddt_lightning.checks import ConfigError, require
from ddt_lightning.data.npz import trajectory_arrays
from ddt_lightning.data.trajectories import TrajectorySet

#: An answer and the label it stands for: the probability that the left snippet is preferred (skip: none).
ANSWERS = {"left": 1.0, "right": 0.0, "equal": 0.5, "skip": None}
MAX_NAME_LENGTH = 64

_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value BLOB NOT NULL)",
    "CREATE TABLE IF NOT EXISTS pairs ("
    " id INTEGER PRIMARY KEY, batch INTEGER NOT NULL,"
    " trajectory0 INTEGER NOT NULL, start0 INTEGER NOT NULL, length0 INTEGER NOT NULL,"
    " trajectory1 INTEGER NOT NULL, start1 INTEGER NOT NULL, length1 INTEGER NOT NULL)",
    "CREATE TABLE IF NOT EXISTS answers ("
    " pair INTEGER NOT NULL REFERENCES pairs(id), labeller TEXT NOT NULL, answer TEXT NOT NULL,"
    " label REAL, answered_at REAL NOT NULL, PRIMARY KEY (pair, labeller))",
)
_TABLES = {"meta", "pairs", "answers"}


def _checked_tables(connection: sqlite3.Connection) -> set[str]:
    """The database's tables; ``sqlite3.DatabaseError`` when it has others and not all of the store's."""
    tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    # Only some of the store's tables and nothing else: a store whose creation was cut short, completed by the caller.
    if not tables <= _TABLES and not _TABLES <= tables:
        names = sorted(tables)
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        raise sqlite3.DatabaseError(f"a database of other tables, {shown}")
    return tables


def open_label_store(path: str | Path, arg: str) -> LabelStore:
    """The :class:`LabelStore` at ``path``; a file that is not one (or a folder) is a one-line ``ConfigError``."""
    try:
        return LabelStore(path)
    except (sqlite3.DatabaseError, OSError) as error:
        # Any other file (or a folder) fails at the store's first statement; a file in the folder's place earlier.
        reason = error.strerror if isinstance(error, OSError) and error.strerror else error
        raise ConfigError(f"{arg} must be a label store (SQLite) but got {str(path)!r} ({reason}).") from None


class AnswerError(ValueError):
    """A request the store refuses, with the HTTP status that says why."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class StoredPair:
    """A pair of the store: its id and each side's ``(trajectory, start, length)`` in the pool."""

    id: int
    sides: tuple[tuple[int, int, int], tuple[int, int, int]]


_PAIR_COLUMNS = "id, trajectory0, start0, length0, trajectory1, start1, length1"


def _stored_pair(row: tuple) -> StoredPair:
    """A ``pairs`` row (:data:`_PAIR_COLUMNS`) as a :class:`StoredPair`."""
    return StoredPair(row[0], (tuple(row[1:4]), tuple(row[4:7])))


def check_labeller(name: object) -> str:
    """The labeller's name, checked: a non-empty string of at most :data:`MAX_NAME_LENGTH` characters."""
    if not isinstance(name, str) or not name.strip():
        raise AnswerError(400, "labeller must be a non-empty name but got " + repr(name) + ".")
    if len(name) > MAX_NAME_LENGTH:
        raise AnswerError(400, f"labeller must be at most {MAX_NAME_LENGTH} characters but got {len(name)}.")
    return name.strip()


def _pool_bytes(pool: TrajectorySet) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **trajectory_arrays(pool))  # the preference file's trajectory arrays
    return buffer.getvalue()


def _pool_of(blob: bytes) -> TrajectorySet:
    with np.load(io.BytesIO(blob), allow_pickle=False) as arrays:
        rewards = torch.from_numpy(arrays["reward"]) if "reward" in arrays.files else None
        names = tuple(str(n) for n in arrays["feature_names"]) if "feature_names" in arrays.files else ()
        return TrajectorySet(torch.from_numpy(arrays["states"]), torch.from_numpy(arrays["state_index"]),
                             torch.from_numpy(arrays["lengths"]), rewards, names)


def _starts_with(pool: TrajectorySet, stored: TrajectorySet) -> bool:
    # Whether the first trajectories of ``pool`` are the stored ones, step for step (padding aside).
    count = stored.num_trajectories
    if pool.num_trajectories < count or not torch.equal(pool.lengths[:count], stored.lengths):
        return False
    steps = min(pool.horizon, stored.horizon)  # the lengths agree, so neither pads inside the other's steps
    valid = torch.arange(steps) < stored.lengths[:, None]
    ours = pool.states[pool.state_index[:count, :steps][valid]]
    return torch.equal(ours, stored.states[stored.state_index[:, :steps][valid]])


class LabelStore:
    """The store at ``path`` (created when missing); ``settings`` strings (the data config, the fit line) persist.

    Args:
        path: the SQLite file.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as connection:
            # Read before anything is written: another program's database (an mlflow.db, say) is refused at once and
            # left as it was, without this store's tables or its journal mode; a store with its tables is only read.
            if not _TABLES <= _checked_tables(connection):
                # The tables are one write transaction, so a program that opens the store while it is being created
                # (the labelling page beside the online loop) sees all of them or none. Checked again under the lock.
                connection.execute("BEGIN IMMEDIATE")
                if not _TABLES <= _checked_tables(connection):
                    for statement in _SCHEMA:
                        connection.execute(statement)
        self._use_wal()
        self._pool: TrajectorySet | None = None

    def _use_wal(self) -> None:
        # Outside any transaction, which may not change the journal mode. SQLite refuses the change at once, without
        # waiting, while another program is creating the store (waiting could deadlock), so it is tried again.
        deadline = time.monotonic() + 30
        with self._connect() as connection:
            if connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal":
                return
            while True:
                try:
                    connection.execute("PRAGMA journal_mode=WAL")
                    return
                except sqlite3.OperationalError as error:
                    if "locked" not in str(error) or time.monotonic() > deadline:
                        raise
                    time.sleep(0.01)

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        # One short-lived connection per call, committed (or rolled back) as a whole.
        connection = sqlite3.connect(self.path, timeout=30)
        try:
            with connection:
                yield connection
        finally:
            connection.close()

    # --- pool and pairs ---------------------------------------------------------------------------------------

    def set_meta(self, key: str, value: str | bytes) -> None:
        """Store one setting."""
        with self._connect() as connection:
            connection.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def meta(self, key: str) -> str | bytes | None:
        """A stored setting, or ``None``."""
        with self._connect() as connection:
            row = connection.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    @property
    def pool(self) -> TrajectorySet:
        """The trajectories the pairs index (read once)."""
        pool = self._stored_pool()
        require(pool is not None, "--store", "a store that holds pairs (give --pairs with --config, or --online-run)",
                str(self.path))
        return pool

    def _stored_pool(self) -> TrajectorySet | None:
        # The stored pool, read from the database the first time only; None while the store holds none.
        if self._pool is None:
            blob = self.meta("pool")
            self._pool = None if blob is None else _pool_of(blob)
        return self._pool

    def add_pairs(self, pool: TrajectorySet, trajectory: torch.Tensor, start: torch.Tensor,
                  length: torch.Tensor) -> list[int]:
        """Add a batch of pairs ``[M, 2]`` over ``pool`` (which replaces the stored pool: it must keep every
        trajectory the stored pairs index, as the online loop's growing pool does); returns their ids.

        Raises:
            ConfigError: for a pool that does not start with the stored one (another run's store).
        """
        self.require_pool(pool)
        with self._connect() as connection:
            connection.execute("INSERT OR REPLACE INTO meta VALUES ('pool', ?)", (_pool_bytes(pool),))
            batch = connection.execute("SELECT COALESCE(MAX(batch), -1) + 1 FROM pairs").fetchone()[0]
            ids = []
            for (t0, t1), (s0, s1), (l0, l1) in zip(trajectory.tolist(), start.tolist(), length.tolist()):
                cursor = connection.execute(
                    "INSERT INTO pairs (batch, trajectory0, start0, length0, trajectory1, start1, length1) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)", (batch, t0, s0, l0, t1, s1, l1))
                ids.append(int(cursor.lastrowid))
        self._pool = pool
        return ids

    def require_pool(self, pool: TrajectorySet) -> None:
        """Refuse ``pool`` unless it starts with the stored pool (a store holds the pairs of one growing pool: the
        pairs of another run's store index other trajectories, and answers would be read against the wrong ones).

        Raises:
            ConfigError: for a store of another pool.
        """
        stored = self._stored_pool()
        if stored is not None:
            require(_starts_with(pool, stored), "store", "a store of this run's trajectories (it holds another "
                    "run's pairs: give each run its own store)", str(self.path))

    def pairs(self) -> list[StoredPair]:
        """Every pair, in order."""
        with self._connect() as connection:
            return [_stored_pair(row) for row in connection.execute(f"SELECT {_PAIR_COLUMNS} FROM pairs ORDER BY id")]

    def pair(self, pair_id: object) -> StoredPair:
        """One pair by id (``AnswerError`` 404 for an unknown one)."""
        if not isinstance(pair_id, int) or isinstance(pair_id, bool):
            raise AnswerError(400, f"pair must be an integer pair id but got {pair_id!r}.")
        with self._connect() as connection:
            row = connection.execute(f"SELECT {_PAIR_COLUMNS} FROM pairs WHERE id = ?", (pair_id,)).fetchone()
        if row is None:
            raise AnswerError(404, f"pair must be the id of a pair in the store but got {pair_id}.")
        return _stored_pair(row)

    # --- answers ----------------------------------------------------------------------------------------------

    def next_pairs(self, labeller: str, count: int = 1) -> list[StoredPair]:
        """The labeller's next ``count`` pairs: the first they have neither answered nor skipped."""
        with self._connect() as connection:
            return [_stored_pair(row) for row in connection.execute(
                f"SELECT {_PAIR_COLUMNS} FROM pairs WHERE id NOT IN (SELECT pair FROM answers WHERE labeller = ?) "
                "ORDER BY id LIMIT ?", (labeller, count))]

    def progress(self, labeller: str) -> tuple[int, int]:
        """``(answered or skipped by the labeller, pairs in all)``."""
        with self._connect() as connection:
            done = connection.execute("SELECT COUNT(*) FROM answers WHERE labeller = ?", (labeller,)).fetchone()[0]
            total = connection.execute("SELECT COUNT(*) FROM pairs").fetchone()[0]
        return int(done), int(total)

    def answer(self, pair_id: object, labeller: object, answer: object, replace: bool = False) -> None:
        """Record (committed at once) the labeller's answer to a pair; ``replace`` changes an earlier one.

        Raises:
            AnswerError: 400 for a malformed answer or name, 404 for an unknown pair, 409 for an answer the labeller
                gave already (without ``replace``) or, with ``replace``, for one they never gave.
        """
        name = check_labeller(labeller)
        if answer not in ANSWERS:
            raise AnswerError(400, f"answer must be one of {sorted(ANSWERS)} but got {answer!r}.")
        pair = self.pair(pair_id)
        with self._connect() as connection:
            # The check and the write are one transaction: two answers at once (a double click, two tabs) would
            # otherwise both pass the check, and the later one overwrite the earlier without a 409.
            connection.execute("BEGIN IMMEDIATE")
            given = connection.execute("SELECT answer FROM answers WHERE pair = ? AND labeller = ?",
                                       (pair.id, name)).fetchone()
            if given is not None and not replace:
                raise AnswerError(409, f"pair must be one that {name} has not answered (undo or edit it instead) "
                                       f"but got {pair.id}, answered {given[0]!r}.")
            if given is None and replace:
                raise AnswerError(409, f"pair must be one that {name} has answered, to edit, but got {pair.id}.")
            connection.execute("INSERT OR REPLACE INTO answers VALUES (?, ?, ?, ?, ?)",
                               (pair.id, name, answer, ANSWERS[answer], time.time()))

    def undo(self, labeller: object) -> int | None:
        """Take back the labeller's latest answer; returns its pair (``None`` when there is none)."""
        name = check_labeller(labeller)
        with self._connect() as connection:
            connection.execute("BEGIN IMMEDIATE")  # two undos at once take back two answers, not one twice
            row = connection.execute("SELECT pair FROM answers WHERE labeller = ? ORDER BY answered_at DESC, "
                                     "rowid DESC LIMIT 1", (name,)).fetchone()
            if row is None:
                return None
            connection.execute("DELETE FROM answers WHERE pair = ? AND labeller = ?", (row[0], name))
        return int(row[0])

    def answers(self, labeller: str | None = None) -> list[tuple[int, str, str, float | None]]:
        """``(pair, labeller, answer, label)`` of every answer (of one labeller), in pair order."""
        with self._connect() as connection:
            if labeller is None:
                rows = connection.execute("SELECT pair, labeller, answer, label FROM answers ORDER BY pair, "
                                          "labeller").fetchall()
            else:
                rows = connection.execute("SELECT pair, labeller, answer, label FROM answers WHERE labeller = ? "
                                          "ORDER BY pair", (labeller,)).fetchall()
        return [(int(p), str(n), str(a), None if label is None else float(label)) for p, n, a, label in rows]

    def batch_labels(self, ids: list[int]) -> list[float] | None:
        """The mean label of each pair of ``ids`` over its labellers (NaN: only skipped), once every pair has at
        least one answer; ``None`` while any is unanswered."""
        answers = self.answers()
        answered = {pair for pair, *_ in answers}
        if any(pair not in answered for pair in ids):
            return None
        means = mean_labels_by_pair(answers)
        return [means.get(pair, float("nan")) for pair in ids]


def mean_labels_by_pair(answers: list[tuple[int, str, str, float | None]]) -> dict[int, float]:
    """Each pair's label averaged over its answers (``LabelStore.answers`` rows) that are not skips; a pair only
    skipped is left out."""
    labels: dict[int, list[float]] = {}
    for pair, _, _, label in answers:
        if label is not None:
            labels.setdefault(pair, []).append(label)
    return {pair: float(np.mean(given)) for pair, given in labels.items()}
