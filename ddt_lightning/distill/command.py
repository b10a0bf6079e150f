"""``ddt-lightning distill``: train a soft decision tree to match a trained reward, and say how closely it does.

The config and the flags are checked first, then the teacher, the data, the student and the objective are built
and checked; only then is the MLflow run started. Every bad input is one ``error:`` line and exit status 2, before
any run exists.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ddt_lightning.checks import ConfigError, exit_2_on_config_error, require
from ddt_lightning.config_files import import_modules, use_tracking_flag
from ddt_lightning.entry import CommandParser, help_description

if TYPE_CHECKING:
    from ddt_lightning.data import PreferenceDataModule
    from ddt_lightning.diagnostics.held_out import HeldOutData
    from ddt_lightning.distill.config import DistillConfig
    from ddt_lightning.distill.objectives import DistillObjective
    from ddt_lightning.interrupt import DeferredInterrupt
    from ddt_lightning.policy.runs import Parent
    from ddt_lightning.reward import LearnedReward
    from ddt_lightning.tree import SoftDecisionTree

DEFAULT_EXPERIMENT = "distill"
CHECKPOINT_NAME = "best-distilled"  # best-*: what load_reward looks for in a run's checkpoint folder and artifacts
RESULTS_ARTIFACT = "distill/results.json"
TEACHER_CHECKPOINT_TAG = "ddt_distill.teacher_checkpoint"
TEACHER_RUN_TAG = "ddt_distill.teacher_run_id"


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; each one, when given, replaces the config's value."""
    parser = CommandParser(prog="ddt-lightning distill", description=help_description(__doc__))
    parser.add_argument("--teacher-ckpt", required=True,
                        help="the teacher reward: a checkpoint written by `ddt-lightning fit` (or its MLflow run id)")
    parser.add_argument("--config", required=True,
                        help="the distill config (YAML): configs/distill_cartpole.yaml or "
                             "configs/distill_mnist_digits.yaml")
    parser.add_argument("--objective", help="regression (standardised rewards) or preferences (the teacher's own)")
    parser.add_argument("--steps", type=int, help="Adam steps of the student's training")
    parser.add_argument("--seed", type=int, help="seeds the student's initial weights and its batches")
    parser.add_argument("--tracking-uri", help="MLflow store (default: MLFLOW_TRACKING_URI, else the config's)")
    parser.add_argument("--experiment", help="MLflow experiment (default: the config's, else <teacher's>-distill)")
    parser.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                        help="import MODULE first: the module of a labeller or reward net of your own that the "
                             "teacher names (repeatable)")
    parser.add_argument("--verbose", action="store_true", help="also print the libraries' own output")
    return parser


def load_config(args: argparse.Namespace) -> DistillConfig:
    """The config with the flags applied (``ConfigError`` on a bad value)."""
    from ddt_lightning.distill.config import load_distill_config

    return load_distill_config(args.config, objective=args.objective, steps=args.steps, seed=args.seed,
                               tracking_uri=args.tracking_uri, experiment=args.experiment)


@exit_2_on_config_error
def main(argv: list[str]) -> int:
    """Run ``ddt-lightning distill``; a bad input is one ``error:`` line and exit status 2."""
    args = build_parser().parse_args(argv)
    with use_tracking_flag(args.tracking_uri):
        import_modules(args.imports, "--import")
        config = load_config(args)
        from ddt_lightning.policy.console import policy_console

        with policy_console(args.verbose):
            return run(config, args.teacher_ckpt)


def run(config: DistillConfig, teacher_source: str) -> int:
    """Build and check everything, then train the student, write its checkpoint and diagnostics, log and print."""
    import torch

    from ddt_lightning.data import PreferenceDataModule
    from ddt_lightning.diagnostics.held_out import held_out_data
    from ddt_lightning.distill.objectives import DistillObjective, TrainingData
    from ddt_lightning.reward import load_reward
    from ddt_lightning.reward.loading import build_object
    from ddt_lightning.tracking import check_tracking_server, resolve_tracking_uri
    from ddt_lightning.tree import SoftDecisionTree

    tracking_uri = resolve_tracking_uri(config.tracking.uri)
    check_tracking_server(tracking_uri)
    teacher = load_reward(teacher_source, tracking_uri=tracking_uri, arg="--teacher-ckpt")
    data_config = config.data or teacher.data_config
    datamodule = build_object(data_config, PreferenceDataModule, "data")
    datamodule.setup("fit")
    require(datamodule.input_dim == teacher.net.input_dim, "data",
            f"a data module with the teacher's {teacher.net.input_dim} input features", datamodule.input_dim)
    torch.manual_seed(config.seed)
    try:
        student = SoftDecisionTree(input_dim=datamodule.input_dim, **config.student)
    except ConfigError as error:  # the tree names its own argument; the config's key is under student
        raise ConfigError(f"student.{error}") from None
    objective = build_object(config.objective, DistillObjective, "objective")
    if config.fit.batch_size is not None:
        require(config.fit.batch_size >= objective.min_batch_items, "fit.batch_size",
                f"an integer >= {objective.min_batch_items} for {type(objective).__name__}", config.fit.batch_size)
    held_out = held_out_data(datamodule)
    training = TrainingData.of(held_out.trajectories, held_out.train_states, datamodule.split_pairs("train"))
    num_items = objective.prepare(teacher.net, student, training)

    from ddt_lightning.policy.runs import Parent, experiment_name, run_under_parent
    from ddt_lightning.tracking import DEFAULT_ARTIFACT_ROOT, MLFlowLogger, tracking_client

    experiment = experiment_name(config.tracking.experiment, tracking_client(tracking_uri), teacher.run_id,
                                 DEFAULT_EXPERIMENT)
    tags = {TEACHER_CHECKPOINT_TAG: str(Path(teacher.source).resolve()), TEACHER_RUN_TAG: teacher.run_id or ""}
    logger = MLFlowLogger(experiment_name=experiment, tracking_uri=tracking_uri, tags=tags)
    parent = Parent(logger.run_id, experiment, tracking_uri)
    # Where `fit` keeps a run's checkpoints (mlruns/<experiment>/<run_id>/checkpoints/ for the SQLite store).
    folder = Path(logger.save_dir or DEFAULT_ARTIFACT_ROOT) / experiment / parent.run_id / "checkpoints"

    def body(interrupt: DeferredInterrupt) -> int:
        from ddt_lightning.distill.objectives import fit_student
        from ddt_lightning.policy.runs import log_params
        from ddt_lightning.tracking import close_run

        client = parent.client
        log_params(client, parent.run_id, {**config.params(), "teacher": type(teacher.net).__name__,
                                           "num_items": num_items})
        client.log_text(parent.run_id, Path(config.path).read_text(), "distill/config.yaml")
        generator = torch.Generator().manual_seed(config.seed)
        fit = fit_student(student, objective, num_items, config.fit, generator, interrupt.check)
        interrupt.check()
        results = finish(config, teacher, student, objective, datamodule, held_out, data_config, fit, parent,
                         folder / f"{CHECKPOINT_NAME}.ckpt")
        print(summary_table(results))
        close_run(client, parent.run_id, "FINISHED")
        return 0

    return run_under_parent(parent, body, f"interrupted: run {parent.run_id} is marked KILLED; nothing was written")


def finish(config: DistillConfig, teacher: LearnedReward, student: SoftDecisionTree, objective: DistillObjective,
           datamodule: PreferenceDataModule, held_out: HeldOutData, data_config: dict[str, Any],
           fit: dict[str, float], parent: Parent, checkpoint: Path) -> dict[str, Any]:
    """Write the student's checkpoint, its diagnostics and fidelity, log them all to the run; returns the results."""
    import tempfile

    from ddt_lightning.checkpoints import write_reward_checkpoint
    from ddt_lightning.diagnostics.callback import log_diagnostics
    from ddt_lightning.diagnostics.outputs import write_diagnostics
    from ddt_lightning.distill.fidelity import fidelity, held_out_pref_acc
    from ddt_lightning.policy.runs import log_metrics

    client = parent.client
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    write_reward_checkpoint(checkpoint, student, data_config, config.fit.lr, config.fit.weight_decay)
    # The folder name is the checkpoint's, as Lightning logs checkpoints: load_reward finds it there by run id.
    client.log_artifact(parent.run_id, str(checkpoint), CHECKPOINT_NAME)
    with tempfile.TemporaryDirectory(prefix="ddt_lightning-distill-") as scratch:
        diagnostics = write_diagnostics(student, datamodule, scratch)
        log_diagnostics(client, parent.run_id, Path(scratch), diagnostics)
    close = fidelity(student, teacher.net, held_out)
    teacher_acc, student_acc = held_out_pref_acc(teacher.net, held_out), held_out_pref_acc(student, held_out)
    temperature = getattr(objective, "used_temperature", None)
    metrics = {**close.metrics(), "distill/loss": fit["loss"], "distill/seconds": fit["seconds"],
               "test/pref_acc": student_acc, "test/teacher_pref_acc": teacher_acc,
               "test/pref_acc_gap": teacher_acc - student_acc,
               **({"distill/temperature": temperature} if temperature is not None else {})}
    log_metrics(client, parent.run_id, metrics)
    results = {"run_id": parent.run_id, "experiment": parent.experiment, "objective": config.objective_name,
               "teacher": {"source": teacher.source, "run_id": teacher.run_id, "class": type(teacher.net).__name__},
               "student_checkpoint": str(checkpoint), "steps": config.fit.steps, "metrics": metrics,
               "diagnostics": diagnostics.metrics, "settings": config.params()}
    client.log_dict(parent.run_id, results, RESULTS_ARTIFACT)
    return results


def summary_table(results: dict[str, Any]) -> str:
    """What the command prints at the end: the fit, preference accuracy of both, the student's fidelity, where."""
    metrics = results["metrics"]
    width = 44
    lines = [f"distill ({results['objective']}): {results['steps']:,} steps in {metrics['distill/seconds']:.1f} s, "
             f"final loss {metrics['distill/loss']:.4f}",
             f"{'':<{width}}{'teacher':>9}{'student':>9}",
             f"{'test/pref_acc (true labels, held-out pairs)':<{width}}{metrics['test/teacher_pref_acc']:>9.3f}"
             f"{metrics['test/pref_acc']:>9.3f}",
             "fidelity to the teacher (held out):"]
    for key, label in (("distill/pearson", "per-state rewards, Pearson"),
                       ("distill/spearman", "trajectory returns, Spearman"),
                       ("distill/epic_distance", "EPIC distance")):
        lines.append(f"  {label:<{width - 2}}{'':>9}{metrics[key]:>9.3f}")
    lines += [f"student checkpoint: {results['student_checkpoint']}",
              f"run {results['run_id']} (experiment {results['experiment']})"]
    return "\n".join(lines)
