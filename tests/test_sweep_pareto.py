"""Sweeps with several objectives: the sweep file's rules, the Pareto front's ranking and figure, and a tiny
multi-objective CartPole sweep that logs its front to the parent run."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib
import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient
from optuna.distributions import IntDistribution
from optuna.trial import TrialState
from sweep_cartpole import SPACE, write_sweep

from ddt_lightning.sweep.command import main
from ddt_lightning.sweep.config import Objective, load_sweep_config
from ddt_lightning.sweep.figures import LABEL_OFFSETS, pareto_front_figure
from ddt_lightning.sweep.trials import rank_front_first

REPO = Path(__file__).resolve().parents[1]
OBJECTIVES = [{"metric": "val/pref_acc", "direction": "maximize"},
              {"metric": "effective_nodes", "direction": "minimize"}]


def dominated(values: tuple[float, float], others: list[tuple[float, float]]) -> bool:
    """Whether another (accuracy to maximise, nodes to minimise) point is as good in both and better in one."""
    return any(acc >= values[0] and nodes <= values[1] and (acc, nodes) != values for acc, nodes in others)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"pruner": {"name": "median", "n_startup_trials": 4}},
         "error: pruner must be absent or {name: none} with several objectives (Optuna does not prune "
         "multi-objective studies) but got {'name': 'median', 'n_startup_trials': 4}."),
        ({"objectives": OBJECTIVES[:1]},
         "error: objectives must be a list of at least two {metric, direction} mappings (one objective goes under "
         "objective) but got [{'metric': 'val/pref_acc', 'direction': 'maximize'}]."),
        ({"objectives": [OBJECTIVES[0], OBJECTIVES[0]]},
         "error: objectives must be a list naming each metric once but got ['val/pref_acc', 'val/pref_acc']."),
        ({"objectives": [OBJECTIVES[0], {"metric": "effective_nodes", "direction": "smaller"}]},
         "error: objectives[1].direction must be one of {'maximize', 'minimize'} but got 'smaller'."),
        ({"objectives": [OBJECTIVES[0], {"metric": "effective_node", "direction": "minimize"}]},
         "error: objectives[1].metric must be one of {'val/loss', 'val/pref_acc', 'val/pref_acc_hard', "
         "'val/return_spearman', 'effective_nodes'} but got 'effective_node'."),
        ({"objectives": [OBJECTIVES[0], {"metric": "effective_nodes"}]},
         "error: objectives[1] must be a mapping of metric and direction but got {'metric': 'effective_nodes'}."),
        # A tie-break belongs to one objective: with several, the Pareto front ranks the trials.
        ({"objectives": [{**OBJECTIVES[0], "tie_break_metric": "val/loss"}, OBJECTIVES[1]]},
         "error: objectives[0] must be a mapping of metric and direction but got {'metric': 'val/pref_acc', "
         "'direction': 'maximize', 'tie_break_metric': 'val/loss'}."),
        ({"objective": {"metric": "val/loss"}},
         "error: objective must be absent when objectives is given (one or several objectives) but got "
         "{'metric': 'val/loss'}."),
        ({"objectives": None, "objective": {"metric": "effective_nodes", "direction": "minimize"}},
         "error: objective.metric must be a metric the fit logs (effective_nodes is measured after the fit: name "
         "it under objectives) but got 'effective_nodes'."),
    ],
)
@pytest.mark.usefixtures("in_tmp_path")  # cwd = tmp_path, no inherited MLflow URI
def test_bad_objectives_and_a_pruner_with_two_objectives_fail_in_one_line(tmp_path, capsys, changes, message):
    path = write_sweep(tmp_path, "bad", 4, objectives=OBJECTIVES)
    spec = {**yaml.safe_load(path.read_text()), **changes}
    path.write_text(yaml.safe_dump({key: value for key, value in spec.items() if value is not None}, sort_keys=False))
    code = main(["--config", str(path)])
    # One line, exit status 2, before any study or run exists.
    assert (code, capsys.readouterr().err.strip().splitlines()) == (2, [message])
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.usefixtures("in_tmp_path")
def test_objectives_whose_directions_differ_from_the_stored_studys_fail_in_one_line(tmp_path, capsys):
    sweep = write_sweep(tmp_path, "front", 2, objectives=OBJECTIVES)
    storage = tmp_path / "mlruns" / "optuna" / "front.journal"
    storage.parent.mkdir(parents=True)
    optuna.create_study(study_name="front", directions=["maximize", "maximize"], storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(storage))))
    assert main(["--config", str(sweep)]) == 2
    assert capsys.readouterr().err == ("error: objectives' directions must be the stored study's ['maximize', "
                                       "'maximize'] but got ['maximize', 'minimize'].\n")


@pytest.mark.usefixtures("in_tmp_path")
def test_one_objective_in_the_other_direction_than_the_stored_studys_fails_in_one_line(tmp_path, capsys):
    sweep = write_sweep(tmp_path, "single", 2)
    sweep.write_text(yaml.safe_dump({**yaml.safe_load(sweep.read_text()),
                                     "objective": {"metric": "val/loss", "direction": "minimize"}}))
    storage = tmp_path / "mlruns" / "optuna" / "single.journal"
    storage.parent.mkdir(parents=True)
    optuna.create_study(study_name="single", direction="maximize", storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(storage))))
    assert main(["--config", str(sweep)]) == 2
    assert capsys.readouterr().err == ("error: objective.direction must be 'maximize' (the stored study's) but got "
                                       "'minimize'.\n")


@pytest.mark.usefixtures("in_tmp_path")
def test_a_null_pruner_reads_as_absent_with_two_objectives(tmp_path):
    path = write_sweep(tmp_path, "nullpruner", 4, objectives=OBJECTIVES)
    path.write_text(yaml.safe_dump({**yaml.safe_load(path.read_text()), "pruner": None}))
    assert load_sweep_config(path).pruner == {"name": "none"}


@pytest.mark.parametrize(("name", "base"), [("cartpole_pareto", "cartpole"), ("mnist_digits_pareto", "mnist_digits")])
def test_the_shipped_pareto_sweep_files_are_valid(name, base):
    sweep = load_sweep_config(REPO / f"sweeps/{name}.yaml")
    assert sweep.base_configs == ((REPO / f"configs/{base}.yaml").resolve(),)
    assert [(o.metric, o.direction) for o in sweep.objectives] == [("val/pref_acc", "maximize"),
                                                                    ("effective_nodes", "minimize")]
    assert sweep.directions == ["maximize", "minimize"]
    assert isinstance(sweep.make_pruner(), optuna.pruners.NopPruner)
    depth = next(p for p in sweep.space if p.key == "model.reward_net.init_args.depth")
    assert depth.low == 1 and depth.high >= 6
    # No WriteDiagnostics in the trials: their figures would cost more than the fit.
    assert not any("WriteDiagnostics" in c["class_path"] for c in sweep.overrides["trainer.callbacks"])


def _two_objective_study(points: dict[int, tuple[float, float]]) -> optuna.Study:
    study = optuna.create_study(directions=["maximize", "minimize"])
    for number in range(max(points) + 1):
        if number in points:
            study.add_trial(optuna.create_trial(values=list(points[number]), params={"depth": number % 4 + 1},
                                                distributions={"depth": IntDistribution(1, 4)}))
        else:
            study.add_trial(optuna.create_trial(state=TrialState.FAIL))
    return study


# (accuracy, effective nodes) per trial number; trial 2 is missing (FAIL). The front: 0, 3, 5 and 6 (5 and 6 tie);
# trial 7 sits just below trial 3.
POINTS = {0: (0.90, 1.0), 1: (0.85, 3.0), 3: (0.97, 3.0), 4: (0.95, 7.0), 5: (0.99, 7.0), 6: (0.99, 7.0),
          7: (0.968, 3.0)}
FRONT = {0, 3, 5, 6}


def test_the_front_is_ranked_first_best_first_by_the_objectives_in_order():
    study = _two_objective_study(POINTS)
    assert {t.number for t in study.best_trials} == FRONT
    objectives = [Objective("val/pref_acc", "maximize", None), Objective("effective_nodes", "minimize", None)]
    ranked = rank_front_first(study.get_trials(), FRONT, objectives)
    # Front by accuracy (5 and 6 tie: by number), then the dominated trials by accuracy, then the failed one.
    assert [t.number for t in ranked] == [5, 6, 3, 0, 7, 4, 1, 2]


def test_the_front_figure_joins_the_front_and_labels_every_point_with_its_trials():
    study = _two_objective_study(POINTS)
    complete = [t for t in study.get_trials() if t.state == TrialState.COMPLETE]
    figure = pareto_front_figure(complete, FRONT, ["val/pref_acc", "effective_nodes"])
    axes = figure.axes[0]
    (line,) = axes.get_lines()
    # The front's points, by effective nodes; 5 and 6 share a point.
    assert list(zip(line.get_xdata(), line.get_ydata())) == [(1.0, 0.90), (3.0, 0.97), (7.0, 0.99)]
    dominated_points = sorted(map(tuple, axes.collections[0].get_offsets().tolist()))
    assert dominated_points == [(3.0, 0.85), (3.0, 0.968), (7.0, 0.95)]
    labels = {text.get_text(): text.xy for text in axes.texts}
    assert labels == {"0": (1.0, 0.90), "1": (3.0, 0.85), "3": (3.0, 0.97), "4": (7.0, 0.95), "5, 6": (7.0, 0.99),
                      "7": (3.0, 0.968)}
    assert (axes.get_xlabel(), axes.get_ylabel()) == ("effective_nodes", "val/pref_acc")
    assert axes.get_title() == "Pareto front: 4 of 7 trials (labels: trial numbers)"
    figure.canvas.draw()
    inside = figure.bbox.padded(1.0)
    extents = [text.get_window_extent(figure.canvas.get_renderer()) for text in axes.texts]
    for text, extent in zip(axes.texts, extents):
        assert inside.contains(extent.x0, extent.y0) and inside.contains(extent.x1, extent.y1), text.get_text()
    # Trials 3 and 7 are a pixel or two apart: the front's label keeps the first place, 7's moves until clear.
    assert not [(a, b) for i, a in enumerate(extents) for b in extents[i + 1:] if a.overlaps(b)]
    offsets = {text.get_text(): text.xyann for text in axes.texts}
    assert offsets["3"] == LABEL_OFFSETS[0] and offsets["7"] != LABEL_OFFSETS[0]
    matplotlib.pyplot.close(figure)


@pytest.mark.slow
def test_a_four_trial_multi_objective_sweep_logs_its_front_to_the_parent(in_tmp_path, monkeypatch, capsys):
    from ddt_lightning.diagnostics.alignment import alignment_report
    from ddt_lightning.diagnostics.effective import effective_tree
    from ddt_lightning.diagnostics.held_out import held_out_data
    from ddt_lightning.reward import load_reward

    monkeypatch.setenv("PYTHONPATH", f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    space = {**SPACE, "model.reward_net.init_args.depth": {"type": "int", "low": 1, "high": 3}}
    sweep = write_sweep(in_tmp_path, "front", 4, max_epochs=3, objectives=OBJECTIVES, space=space)
    assert main(["--config", str(sweep)]) == 0
    uri = f"sqlite:///{in_tmp_path}/mlruns/mlflow.db"
    study = optuna.load_study(study_name="front", storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(in_tmp_path / "mlruns/optuna/front.journal"))))
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 4
    client = MlflowClient(uri)
    for trial in trials:
        run_id = trial.user_attrs["mlflow_run_id"]
        history = [m.value for m in client.get_metric_history(run_id, "val/pref_acc")]
        reward = load_reward(run_id, uri)  # the best checkpoint
        data = reward.data_module()
        data.prepare_data()
        data.setup("fit")
        held_out = held_out_data(data)
        nodes = len(effective_tree(reward.net, data.trajectories.states.flatten(1)[held_out.train_states]).nodes())
        # Accuracy from its best epoch; size and EPIC from its best checkpoint's tree.
        assert trial.values == [pytest.approx(max(history)), nodes]
        epic = alignment_report(reward.net, held_out)["epic_distance"]["soft"]
        assert trial.user_attrs["epic_distance"] == pytest.approx(epic)
        assert trial.intermediate_values == {}  # nothing reported: no pruning callback
        metrics = client.get_run(run_id).data.metrics
        assert metrics["sweep/effective_nodes"] == nodes and metrics["sweep/epic_distance"] == pytest.approx(epic)
    points = {t.number: tuple(t.values) for t in trials}
    front = {n for n, values in points.items() if not dominated(values, list(points.values()))}
    assert {t.number for t in study.best_trials} == front
    (parent,) = client.search_runs([client.get_experiment_by_name("front-sweep").experiment_id],
                                   "tags.`ddt_sweep.role` = 'parent'")
    parent_id = parent.info.run_id
    assert parent.data.metrics["pareto_front_size"] == len(front)
    logged = json.loads(Path(client.download_artifacts(parent_id, "pareto_front.json")).read_text())
    by_number = {t.number: t for t in trials}
    assert {row["trial"] for row in logged["trials"]} == front
    for row in logged["trials"]:
        trial = by_number[row["trial"]]
        assert [row["val/pref_acc"], row["effective_nodes"]] == trial.values
        assert (row["epic_distance"], row["run_id"]) == (trial.user_attrs["epic_distance"],
                                                        trial.user_attrs["mlflow_run_id"])
    table = Path(client.download_artifacts(parent_id, "pareto_front.md")).read_text().splitlines()
    assert table[0] == "| trial | val/pref_acc | effective_nodes | EPIC | child run |"
    assert [line.split(" | ")[-1].rstrip(" |") for line in table[2:]] == [r["run_id"] for r in logged["trials"]]
    figures = {a.path for a in client.list_artifacts(parent_id, "figures")}
    assert "figures/pareto_front.png" in figures and "figures/optimization_history.png" in figures
    out = capsys.readouterr().out.splitlines()
    assert all(" COMPLETE val/pref_acc=" in line and " effective_nodes=" in line for line in out[:4])
    plural = "" if len(front) == 1 else "s"
    assert out[5] == f"Pareto front: {len(front)} trial{plural} ({', '.join(map(str, sorted(front)))})"


def test_the_front_line_runs_by_effective_nodes_whatever_order_the_trials_finished_in():
    study = _two_objective_study({0: (0.99, 7.0), 1: (0.90, 1.0), 2: (0.97, 3.0)})
    figure = pareto_front_figure(study.get_trials(), {0, 1, 2}, ["val/pref_acc", "effective_nodes"])
    (line,) = figure.axes[0].get_lines()
    assert list(line.get_xdata()) == [1.0, 3.0, 7.0] and list(line.get_ydata()) == [0.90, 0.97, 0.99]
    matplotlib.pyplot.close(figure)
