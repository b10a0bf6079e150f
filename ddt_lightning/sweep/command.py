"""``ddt-lightning sweep``: check the sweep file, run K workers on one study, print the top trials.

Lightning is imported only once the sweep file has been checked and trials are about to run, so that
``--help`` and a bad sweep file answer without it.
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import signal
import sys
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING

from ddt_lightning import quiet
from ddt_lightning.checks import exit_2_on_config_error, require_int_at_least
from ddt_lightning.entry import INTERRUPTED, CommandParser, help_description

if TYPE_CHECKING:
    from ddt_lightning.sweep.config import SweepConfig
    from ddt_lightning.sweep.worker import Session


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; each one, when given, replaces the sweep file's value."""
    parser = CommandParser(
        prog="ddt-lightning sweep", description=help_description(__doc__),
        epilog="A sweep file with several objectives (objectives:) runs a multi-objective study, which Optuna does "
               "not prune: its trials run without a pruner, and a sweep file that names one is refused.")
    parser.add_argument("--config", required=True, help="the sweep file (YAML)")
    parser.add_argument("--n-trials", type=int, default=None,
                        help="finished (COMPLETE or PRUNED) trials the study should hold in total")
    parser.add_argument("--timeout", type=float, default=None,
                        help="seconds after which each worker starts no new trial")
    parser.add_argument("--storage", default=None,
                        help="an SQLAlchemy URL or a journal file path (default mlruns/optuna/<study>.journal)")
    parser.add_argument("--study-name", default=None, help="the Optuna study (and MLflow parent run) name")
    parser.add_argument("--workers", type=int, default=1, help="worker processes on this host")
    parser.add_argument("--top", type=int, default=10, help="trials in the summary table")
    parser.add_argument("--summary", action=argparse.BooleanOptionalAction, default=True,
                        help="print the summary table at the end")
    parser.add_argument("--verbose", action="store_true",
                        help="also print each trial's Lightning and Optuna output (banners, restores, test tables)")
    return parser


# Forked workers inherit this process's imports, about 10 s of start-up each on a 2-core machine. Where fork is
# not the platform's safe default (macOS, Windows) they start as fresh interpreters instead.
START_METHOD = "fork" if sys.platform == "linux" else "spawn"
# How long a stopped worker gets to end its trial and run before it is terminated.
CHILD_STOP_SECONDS = 30.0


def _worker_process(sweep: SweepConfig, start: Connection, verbose: bool) -> None:
    """A launched worker: wait until the launcher has joined the study, then run trials."""
    # The launcher stops a worker with SIGINT (see run); a sweep started in the background by a shell inherits SIGINT
    # ignored, and then that would do nothing. No terminal's Ctrl-C reaches a background job, so nothing else changes.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from ddt_lightning.checks import ConfigError
    from ddt_lightning.sweep.worker import run_worker

    try:
        if not start.recv():
            return
        with quiet.sweep_console(verbose):
            run_worker(sweep)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:  # its trial and run are ended already; the launcher says what happened
        sys.exit(INTERRUPTED)


def run(sweep: SweepConfig, workers: int, verbose: bool = False) -> Session:
    """Run the sweep in this process and ``workers - 1`` child processes, all sharing the study storage.

    This process prints the progress bar and one line per finished trial, whichever worker ran it.
    """
    # Imported before the workers start, so that forked ones inherit Lightning already imported.
    from ddt_lightning.sweep.report import Progress
    from ddt_lightning.sweep.runs import client
    from ddt_lightning.sweep.worker import join_study, run_worker
    from ddt_lightning.tracking import ended_on_error

    context = multiprocessing.get_context(START_METHOD)
    gates, processes = [], []
    # Start the children before this process opens any database connection, which a forked child must not share.
    for number in range(1, workers):
        receive, send = context.Pipe(duplex=False)
        process = context.Process(target=_worker_process, args=(sweep, receive, verbose),
                                  name=f"sweep-worker-{number}")
        process.start()
        gates.append(send)
        processes.append(process)

    def stop_children(interrupted: bool) -> None:
        for gate in gates:
            with contextlib.suppress(OSError):  # the child may be gone already
                gate.send(False)  # a child still waiting leaves quietly
        for process in processes:
            if not interrupted and process.is_alive():
                # A running trial is stopped as Ctrl-C stops it, so its trial ends FAIL and its run KILLED (SIGTERM
                # left both RUNNING). After a Ctrl-C the children had it too, and a second would cut their cleanup.
                with contextlib.suppress(ProcessLookupError):
                    os.kill(process.pid, signal.SIGINT)
        for process in processes:
            process.join(CHILD_STOP_SECONDS)
            if process.is_alive():  # one that ignores SIGINT (started in the background by a shell)
                process.terminate()
                process.join()

    try:
        # Join first, so the study and the parent run exist (and the storage is known reachable) before any child.
        session = join_study(sweep)
    except BaseException as error:
        stop_children(isinstance(error, KeyboardInterrupt))
        raise
    # A sweep stopped by an error or Ctrl-C ends its parent run FAILED or KILLED; rerunning the command reopens it.
    with ended_on_error(client(sweep), session.parent_run_id):
        progress = Progress(session)
        try:
            for gate in gates:
                gate.send(True)
            run_worker(sweep, session, report=progress)
            for process in processes:
                process.join()
            progress(session)  # the children's last trials
        except BaseException as error:
            stop_children(isinstance(error, KeyboardInterrupt))
            raise
        finally:
            progress.close()
        failed = [process.exitcode for process in processes if process.exitcode != 0]
        if failed:
            raise RuntimeError(f"{len(failed)} of {workers} sweep workers failed (exit codes {failed}).")
    return session


@exit_2_on_config_error
def main(argv: list[str]) -> int:
    """Run ``ddt-lightning sweep``; a bad sweep file or storage is one ``error:`` line and exit code 2."""
    args = build_parser().parse_args(argv)
    from ddt_lightning.sweep.config import load_sweep_config
    from ddt_lightning.sweep.storage import check_parallel_storage, storage_location

    require_int_at_least(args.workers, "--workers", 1)
    require_int_at_least(args.top, "--top", 1)
    sweep = load_sweep_config(args.config, args.n_trials, args.timeout, args.storage, args.study_name)
    check_parallel_storage(storage_location(sweep.storage, sweep.study_name), args.workers)
    from ddt_lightning.sweep.runs import client
    from ddt_lightning.tracking import check_tracking_server, ended_on_error

    # Before the corner checks build any trial, and naming how a sweep file (not a fit's flag) sets the store.
    check_tracking_server(sweep.tracking_uri, flag="the sweep file's overrides: trainer.logger.init_args.tracking_uri")
    try:
        with quiet.sweep_console(args.verbose):
            from ddt_lightning.sweep.objective import check_trial_settings

            check_trial_settings(sweep)
            session = run(sweep, args.workers, args.verbose)
            from ddt_lightning.sweep.worker import finish_study

            with ended_on_error(client(sweep), session.parent_run_id):
                figures = finish_study(session)
    except KeyboardInterrupt:
        print(f"interrupted: the running trials' runs and the parent run are KILLED; rerun the same command to go on "
              f"(study {sweep.study_name!r} keeps every finished trial)", file=sys.stderr)
        return INTERRUPTED
    if args.summary:
        from ddt_lightning.sweep.report import summary_table

        print(summary_table(session, args.top))
        print(f"study figures on the parent run: {', '.join(figures) or 'none yet'}")
    from ddt_lightning.sweep.trials import count_trials

    finished = count_trials(session.study.get_trials(deepcopy=False)).finished
    if finished < sweep.n_trials:  # only --timeout ends a sweep short of its budget without an error
        print(f"stopped by --timeout after {finished} of {sweep.n_trials} trials; the parent run stays RUNNING, and "
              "rerunning the same command runs the rest", file=sys.stderr)
    return 0
