"""``ddt-lightning sweep``: check the sweep file, run K workers on one study, print the top trials."""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import sys
import warnings
from multiprocessing.connection import Connection

import optuna

from ddt_lightning.checks import ConfigError
from ddt_lightning.sweep.config import SweepConfig, load_sweep_config
from ddt_lightning.sweep.runs import CHILD_RUN_ATTR, TIE_BREAK_ATTR, rank_trials
from ddt_lightning.sweep.storage import check_parallel_storage, storage_location
from ddt_lightning.sweep.worker import Session, finish_study, join_study, run_worker


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; each one, when given, replaces the sweep file's value."""
    parser = argparse.ArgumentParser(prog="ddt-lightning sweep", description=__doc__)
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
    return parser


def summary_table(session: Session, top: int) -> str:
    """The top trials, best first: number, state, objective, tie-break, params, MLflow run id."""
    sweep = session.sweep
    ranked = rank_trials(session.study, sweep)[:top]
    keys = [param.key for param in sweep.space]
    header = ["trial", "state", sweep.objective.metric, sweep.objective.tie_break_metric or "tie-break", *keys,
              "run_id"]
    rows = [header]
    for trial in ranked:
        tie = trial.user_attrs.get(TIE_BREAK_ATTR)
        rows.append([
            str(trial.number), trial.state.name,
            "" if trial.value is None else f"{trial.value:.4f}", "" if tie is None else f"{tie:.4f}",
            *(_format_value(trial.params.get(key)) for key in keys), str(trial.user_attrs.get(CHILD_RUN_ATTR, "")),
        ])
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * width for width in widths))
    counts = {}
    for trial in session.study.get_trials(deepcopy=False):
        counts[trial.state.name] = counts.get(trial.state.name, 0) + 1
    tally = ", ".join(f"{count} {state}" for state, count in sorted(counts.items()))
    return f"study {sweep.study_name!r}: {tally}; parent run {session.parent_run_id}\n" + "\n".join(lines)


def _format_value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


# Forked workers inherit this process's imports, about 10 s of start-up each on a 2-core machine. Where fork is
# not the platform's safe default (macOS, Windows) they start as fresh interpreters instead.
START_METHOD = "fork" if sys.platform == "linux" else "spawn"


def _quiet_libraries() -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # Trials call the CLI with explicit args while sys.argv holds the sweep's own; that is intended here.
    warnings.filterwarnings("ignore", message=r".*args parameter is intended to run from within Python.*")


def _worker_process(sweep: SweepConfig, start: Connection) -> None:
    """A launched worker: wait until the launcher has joined the study, then run trials."""
    if not start.recv():
        return
    _quiet_libraries()
    try:
        run_worker(sweep)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)


def run(sweep: SweepConfig, workers: int) -> Session:
    """Run the sweep in this process and ``workers - 1`` child processes, all sharing the study storage."""
    context = multiprocessing.get_context(START_METHOD)
    gates, processes = [], []
    # Start the children before this process opens any database connection, which a forked child must not share.
    for number in range(1, workers):
        receive, send = context.Pipe(duplex=False)
        process = context.Process(target=_worker_process, args=(sweep, receive), name=f"sweep-worker-{number}")
        process.start()
        gates.append(send)
        processes.append(process)
    try:
        # Join first, so the study and the parent run exist (and the storage is known reachable) before any child.
        session = join_study(sweep)
        for gate in gates:
            gate.send(True)
        run_worker(sweep, session)
    except BaseException:
        for gate, process in zip(gates, processes):
            with contextlib.suppress(OSError):  # the child may be gone already
                gate.send(False)  # a child still waiting leaves quietly; one already running is stopped
            process.terminate()
            process.join()
        raise
    for process in processes:
        process.join()
    failed = [process.exitcode for process in processes if process.exitcode != 0]
    if failed:
        raise RuntimeError(f"{len(failed)} of {workers} sweep workers failed (exit codes {failed}).")
    return session


def main(argv: list[str]) -> int:
    """Run ``ddt-lightning sweep``; a bad sweep file or storage is one ``error:`` line and exit code 2."""
    args = build_parser().parse_args(argv)
    _quiet_libraries()
    try:
        if args.workers < 1:
            raise ConfigError(f"--workers must be an integer >= 1 but got {args.workers!r}.")
        sweep = load_sweep_config(args.config, args.n_trials, args.timeout, args.storage, args.study_name)
        check_parallel_storage(storage_location(sweep.storage, sweep.study_name), args.workers)
        session = run(sweep, args.workers)
    except ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    figures = finish_study(session)
    if args.summary:
        print(summary_table(session, args.top))
        print(f"study figures on the parent run: {', '.join(figures) or 'none yet'}")
    return 0
