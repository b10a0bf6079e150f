"""Running a call's runs: in this process, or ``K`` at a time in worker processes, each run's MLflow child closed
FINISHED, FAILED or KILLED.

Who writes to MLflow: this process (the launcher) makes every run, logs every result and closes every run; a
worker writes only its own run's learning curve, in a few large batches. A local SQLite store takes one writer
at a time and makes the others wait, so few and short writes from workers keep them from waiting on each other
(and no run is left RUNNING because a worker died mid-write: the launcher closes it).

A Ctrl-C only sets a flag, raised as ``KeyboardInterrupt`` at the next safe point (a vector step of a run in this
process, or the launcher's wait for its workers), never inside an MLflow write; a second Ctrl-C interrupts at once.
Workers ignore Ctrl-C: the launcher stops them and marks their runs KILLED.
"""

from __future__ import annotations

import multiprocessing
import signal
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from ddt_lightning.checks import ConfigError
from ddt_lightning.interrupt import DeferredInterrupt
from ddt_lightning.policy.console import policy_console
from ddt_lightning.policy.results import RunResult
from ddt_lightning.policy.runs import Parent, create_child, finish_child
from ddt_lightning.policy.training import RunJob, train_and_evaluate
from ddt_lightning.tracking import close_run, ended_on_error

# Workers fork from a server process that has imported torch and SB3 but holds no MLflow store connection: a
# plainly forked worker would share the launcher's open SQLite connections (unsafe across fork), and a spawned one
# would import torch and SB3 afresh for every run. Where there is no forkserver (Windows), spawn.
START_METHOD = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
PRELOAD = ["ddt_lightning.policy.training", "ddt_lightning.policy.console", "optuna"]
# Seconds between the launcher's looks at a pending Ctrl-C while it waits for workers.
POLL_SECONDS = 0.5


class RunFailed(RuntimeError):
    """A run raised in its worker; the message holds the worker's traceback."""


def _worker(job: RunJob, send: Connection) -> None:
    """A worker process: run one job and send back ``("ok", result)`` or ``("error", (exception, traceback))``."""
    # The launcher handles Ctrl-C and stops this process.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with policy_console(job.verbose):
            result = train_and_evaluate(job)
        send.send(("ok", result))
    except BaseException as error:  # noqa: BLE001 - sent to the launcher, which marks the run FAILED
        text = traceback.format_exc()
        try:
            send.send(("error", (error, text)))
        except Exception:  # noqa: BLE001 - an exception that does not pickle goes as its traceback alone
            send.send(("error", (None, text)))
    finally:
        send.close()


def _raise_worker_error(job: RunJob, payload: tuple[BaseException | None, str]) -> None:
    error, text = payload
    if isinstance(error, ConfigError):
        raise error
    raise RunFailed(f"run {job.variant} seed {job.seed} failed in its worker:\n{text}")


def run_jobs(parent: Parent, keys: Sequence[tuple[str, int]], make_job: Callable[[tuple[str, int], str], RunJob],
             params: Callable[[tuple[str, int]], dict[str, Any]], workers: int, interrupt: DeferredInterrupt,
             on_result: Callable[[RunResult], None]) -> None:
    """Run ``keys`` ((variant, seed) pairs), each in a new child run of ``parent``; ``on_result`` gets each result.

    A run that raises ends FAILED and stops the call (a bug or bad input, not bad luck); runs stopped with it, or
    by a Ctrl-C, end KILLED. The exception is raised again.
    """
    if workers == 1:
        _run_here(parent, keys, make_job, params, interrupt, on_result)
    else:
        _run_in_workers(parent, keys, make_job, params, workers, interrupt, on_result)


def _run_here(parent: Parent, keys: Sequence[tuple[str, int]], make_job: Callable[[tuple[str, int], str], RunJob],
              params: Callable[[tuple[str, int]], dict[str, Any]], interrupt: DeferredInterrupt,
              on_result: Callable[[RunResult], None]) -> None:
    for key in keys:
        interrupt.check()
        run_id = create_child(parent, *key, params(key))
        with ended_on_error(parent.client, run_id):
            result = train_and_evaluate(make_job(key, run_id), interrupt.check)
        _finish(parent, result, on_result)


def _finish(parent: Parent, result: RunResult, on_result: Callable[[RunResult], None]) -> None:
    """Log a run's result and close it FINISHED (FAILED if logging fails), then report it."""
    try:
        finish_child(parent, result)
    except BaseException:
        close_run(parent.client, result.run_id, "FAILED")
        raise
    on_result(result)


def _run_in_workers(parent: Parent, keys: Sequence[tuple[str, int]],
                    make_job: Callable[[tuple[str, int], str], RunJob],
                    params: Callable[[tuple[str, int]], dict[str, Any]], workers: int, interrupt: DeferredInterrupt,
                    on_result: Callable[[RunResult], None]) -> None:
    context = multiprocessing.get_context(START_METHOD)
    if START_METHOD == "forkserver":
        context.set_forkserver_preload(PRELOAD)
    queue = list(keys)
    running: dict[Connection, tuple[multiprocessing.process.BaseProcess, RunJob]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                key = queue.pop(0)
                job = make_job(key, create_child(parent, *key, params(key)))
                receive, send = context.Pipe(duplex=False)
                process = context.Process(target=_worker, args=(job, send),
                                          name=f"policy-{job.variant}-seed{job.seed}")
                try:
                    process.start()
                except BaseException:
                    close_run(parent.client, job.run_id, "FAILED")
                    raise
                send.close()  # the worker holds the only write end: its exit reads as end of file here
                running[receive] = (process, job)
            for reader in wait(list(running), timeout=POLL_SECONDS):
                process, job = running[reader]
                try:
                    status, payload = reader.recv()
                except EOFError:
                    status, payload = "error", None
                process.join()
                del running[reader]
                reader.close()
                if payload is None:
                    payload = (None, f"the worker exited with code {process.exitcode} before sending a result")
                if status == "ok":
                    _finish(parent, payload, on_result)
                else:
                    close_run(parent.client, job.run_id, "FAILED")
                    _raise_worker_error(job, payload)
            interrupt.check()
    except BaseException:
        for reader, (process, job) in running.items():
            process.terminate()
            process.join()
            reader.close()
            close_run(parent.client, job.run_id, "KILLED")
        raise
