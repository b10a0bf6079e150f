"""``ddt-lightning online``: ask for the labels that teach the tree most, round after round, and refit on them.

The config and the flags are checked first (one ``error:`` line and exit status 2 for a bad one); only then are
torch, MLflow and SB3 imported and the parent run started.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from ddt_lightning.checks import exit_2_on_config_error, require_writable_folder
from ddt_lightning.config_files import use_tracking_flag
from ddt_lightning.entry import CommandParser, help_description

if TYPE_CHECKING:
    from ddt_lightning.interrupt import DeferredInterrupt
    from ddt_lightning.online.config import OnlineConfig


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; each one, when given, replaces the config's value."""
    parser = CommandParser(prog="ddt-lightning online", description=help_description(__doc__))
    parser.add_argument("--config", required=True, help="the online config (YAML): configs/online_cartpole.yaml")
    parser.add_argument("--rounds", type=int, help="rounds of collect, select, label and refit")
    parser.add_argument("--labels-per-round", type=int, help="the same label budget every round (replaces labels)")
    parser.add_argument("--selection", help="random, uncertainty or disagreement")
    parser.add_argument("--policy-timesteps", type=int, help="PPO steps per round (0: no policy, random trajectories)")
    parser.add_argument("--seed", type=int, help="seeds the data, candidates, bootstraps, labeller and PPO")
    parser.add_argument("--out-dir", help="folder of the round files (each call writes <out-dir>/<parent run id>)")
    parser.add_argument("--resume", metavar="PARENT_RUN_ID",
                        help="the parent run of an interrupted call with these settings: go on after its last round")
    parser.add_argument("--tracking-uri", help="MLflow store (default: MLFLOW_TRACKING_URI, else the config's)")
    parser.add_argument("--experiment", help="MLflow experiment (default: the config's, else online)")
    parser.add_argument("--verbose", action="store_true", help="also print the libraries' own output")
    return parser


def load_config(args: argparse.Namespace) -> OnlineConfig:
    """The config with the flags applied (``ConfigError`` on a bad value)."""
    from ddt_lightning.online.config import load_online_config

    return load_online_config(args.config, rounds=args.rounds, labels_per_round=args.labels_per_round,
                              selection=args.selection, policy_timesteps=args.policy_timesteps, seed=args.seed,
                              out_dir=args.out_dir, tracking_uri=args.tracking_uri, experiment=args.experiment)


@exit_2_on_config_error
def main(argv: list[str]) -> int:
    """Run ``ddt-lightning online``; a bad input is one ``error:`` line and exit status 2."""
    args = build_parser().parse_args(argv)
    with use_tracking_flag(args.tracking_uri):
        config = load_config(args)
        from ddt_lightning.tracking import check_tracking_server, resolve_tracking_uri

        # Before the out dir is made, so that an unreachable store leaves no empty folder behind.
        check_tracking_server(resolve_tracking_uri(config.tracking.uri))
        from ddt_lightning.policy.console import policy_console

        with policy_console(args.verbose):
            return run(config, args.resume, "--out-dir" if args.out_dir is not None else "out_dir")


def run(config: OnlineConfig, resume: str | None, out_dir_arg: str) -> int:
    """Open (or resume) the parent run and run the rounds; Ctrl-C marks it KILLED and says how to go on."""
    from ddt_lightning.online.loop import OnlineLoop, results, round_line, summary_table
    from ddt_lightning.online.runs import DEFAULT_EXPERIMENT, create_parent, resume_parent, set_folder
    from ddt_lightning.policy.console import Progress
    from ddt_lightning.policy.runs import run_under_parent
    from ddt_lightning.tracking import close_run, retry_locked
    from ddt_lightning.tracking import resolve_tracking_uri

    tracking_uri = resolve_tracking_uri(config.tracking.uri)
    loop = OnlineLoop(config)
    if resume is None:
        # After the loop's checks, so that a refused setting leaves no empty folder behind; before the parent run,
        # since the round folder goes under it: a folder that cannot be made must not leave that run RUNNING.
        require_writable_folder(config.out_dir, out_dir_arg)
    settings = json.loads(json.dumps(config.run_settings()))
    if resume is not None:
        parent, folder = resume_parent(tracking_uri, resume, settings)
    else:
        params = {"rounds": config.rounds, "selection": config.selection["class_path"].rpartition(".")[2],
                  "budgets": ",".join(str(b) for b in config.budgets()), "candidate_factor": config.candidate_factor,
                  "policy_timesteps": config.policy.timesteps, "seed": config.seed}
        parent = create_parent(tracking_uri, config.tracking.experiment or DEFAULT_EXPERIMENT, settings, params,
                               Path(config.path).read_text())
        folder = Path(config.out_dir) / parent.run_id

    def rounds(interrupt: DeferredInterrupt) -> int:
        # Everything after the parent run exists happens in here, so that a failure ends it FAILED, not RUNNING.
        if resume is None:
            folder.mkdir(parents=True, exist_ok=True)
            set_folder(parent, folder)
        loop.attach(parent, folder)
        if (hint := loop.labeller.answer_hint(parent.run_id, tracking_uri)) is not None:
            print(hint, flush=True)
        progress = Progress(config.rounds, loop.finished_round() + 1, desc="online", unit="round")
        try:
            rows = loop.run(interrupt, lambda row: progress(round_line(row)))
        finally:
            progress.close()
        retry_locked(lambda: parent.client.log_dict(parent.run_id, results(rows), "online/results.json"))
        print(summary_table(rows))
        print(f"parent run {parent.run_id} (experiment {parent.experiment}); round files in {folder}")
        close_run(parent.client, parent.run_id, "FINISHED")
        return 0

    return run_under_parent(parent, rounds, f"interrupted: no answered label is lost; add --resume {parent.run_id} "
                            "to the same command to go on after the last finished round")
