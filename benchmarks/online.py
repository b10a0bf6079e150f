"""The online loop's numbers: label efficiency of the selection rules (CartPole, MNIST), the online loop with PPO,
and the cost of the batched ensemble.

    python -m benchmarks.online --only label_efficiency   # CartPole, offline pool, 50 labels a round, 5 seeds
    python -m benchmarks.online --only label_efficiency_fine  # the same, 10 labels a round up to 200
    python -m benchmarks.online --only mnist               # MNIST 0-9 gridworld, depth 4, 250 labels a round
    python -m benchmarks.online --only ppo                 # `online` with PPO, <= 600 labels, seeds 0, 1, 2
    python -m benchmarks.online --only ensemble_cost       # K = 5 trees fit together against one tree

The label-efficiency runs drive :class:`~ddt_lightning.online.loop.OnlineLoop` in this process (one MLflow store in
a temporary folder), each rule on the same seeds: every rule sees the same candidates for the same seed. The PPO
runs are the command itself in a fresh process. Each part merges its own section into ``benchmarks/results.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmarks.results_store import RESULTS_PATH, command_line, write_section

ROOT = Path(__file__).resolve().parent.parent
CARTPOLE_CONFIG = "configs/online_cartpole.yaml"
MNIST_CONFIG = "configs/online_mnist.yaml"
FIGURES = {"label_efficiency": ROOT / "docs" / "online-label-efficiency.png",
           "label_efficiency_fine": ROOT / "docs" / "online-label-efficiency-fine.png"}
SEEDS = (0, 1, 2, 3, 4)
# The rules compared: the three named ones, and the two that discount predicted ties.
RULES: dict[str, dict[str, Any]] = {
    "random": {"class_path": "ddt_lightning.online.RandomSelection", "init_args": {}},
    "uncertainty": {"class_path": "ddt_lightning.online.UncertaintySelection", "init_args": {}},
    "disagreement": {"class_path": "ddt_lightning.online.DisagreementSelection", "init_args": {"ensemble_size": 5}},
    "uncertainty_discount_ties": {"class_path": "ddt_lightning.online.UncertaintySelection",
                                  "init_args": {"discount_ties": True}},
    "disagreement_discount_ties": {"class_path": "ddt_lightning.online.DisagreementSelection",
                                   "init_args": {"ensemble_size": 5, "discount_ties": True}},
}
TARGET_ACC = 0.95
MAX_LABELS = 2000
CURVE_LABELS = 500  # every run goes at least this far, for the curve


def run_rounds(config_path: Path, rule: str, seed: int, store: Path, until: Any, overrides: dict[str, Any]
               ) -> list[dict[str, Any]]:
    """One loop run in this process; returns its rows (labels, pref_acc, ...)."""
    from ddt_lightning.interrupt import DeferredInterrupt
    from ddt_lightning.online.config import load_online_config
    from ddt_lightning.online.loop import OnlineLoop
    from ddt_lightning.online.runs import create_parent, set_folder

    config = load_online_config(config_path, seed=seed, policy_timesteps=0, tracking_uri=f"sqlite:///{store}/mlflow.db",
                                out_dir=str(store / "rounds"), **overrides)
    config = replace(config, selection=RULES[rule])
    loop = OnlineLoop(config)
    parent = create_parent(config.tracking.uri, "online-benchmark", {"rule": rule, "seed": seed}, {},
                           config_path.read_text())
    folder = Path(config.out_dir) / parent.run_id
    folder.mkdir(parents=True)
    set_folder(parent, folder)
    loop.attach(parent, folder)
    with DeferredInterrupt() as interrupt:
        rows = loop.run(interrupt, lambda row: None, until)
    return [vars(row) for row in rows]


def labels_needed(rows: list[dict[str, Any]]) -> int | None:
    """The labels of the first round whose held-out pref_acc reaches the target, else ``None``."""
    return next((row["labels"] for row in rows if row["pref_acc"] >= TARGET_ACC), None)


def label_efficiency(store: Path, per_round: int = 50, max_labels: int = MAX_LABELS,
                     curve_labels: int = CURVE_LABELS) -> dict[str, Any]:
    """CartPole: per rule and seed, pref_acc after each round of ``per_round`` labels, and the labels needed for
    0.95 (each run goes on to ``curve_labels`` for the curve, and at most to ``max_labels``)."""
    def until(rows: list[Any]) -> bool:
        last = rows[-1]
        return last.labels >= max_labels or (last.labels >= curve_labels and any(r.pref_acc >= TARGET_ACC
                                                                                  for r in rows))

    runs: dict[str, dict[str, Any]] = {}
    for rule in RULES:
        for seed in SEEDS:
            started = time.perf_counter()
            rows = run_rounds(ROOT / CARTPOLE_CONFIG, rule, seed, store, until,
                              {"rounds": max_labels // per_round, "labels_per_round": per_round})
            runs.setdefault(rule, {})[str(seed)] = {
                "labels_needed": labels_needed(rows), "seconds": time.perf_counter() - started,
                "curve": [[row["labels"], row["pref_acc"], row["ties_share"]] for row in rows]}
            print(f"{rule} seed {seed}: labels needed {runs[rule][str(seed)]['labels_needed']}", flush=True)
    medians = {}
    for rule, by_seed in runs.items():
        needed = [run["labels_needed"] if run["labels_needed"] is not None else float("inf")
                  for run in by_seed.values()]
        medians[rule] = statistics.median(needed)
    # Ties (every rule at the first round, say) are broken by the median labels to 0.99 on the same curves.
    strict = {rule: statistics.median(next((labels for labels, acc, _ in run["curve"] if acc >= 0.99), float("inf"))
                                      for run in by_seed.values()) for rule, by_seed in runs.items()}
    best = min((rule for rule in RULES if rule != "random"), key=lambda rule: (medians[rule], strict[rule]))
    ratio = medians[best] / medians["random"]
    return {"config": CARTPOLE_CONFIG, "labels_per_round": per_round, "max_labels": max_labels,
            "curve_labels": curve_labels, "target_pref_acc": TARGET_ACC, "seeds": list(SEEDS), "runs": runs,
            "median_labels_needed": medians, "best_rule": best, "best_over_random": ratio,
            "targets": {"best_over_random_le_0.8": ratio <= 0.8}}


def mnist_efficiency(store: Path) -> dict[str, Any]:
    """MNIST 0-9 (gridworld, depth 4): held-out pref_acc at 250, 500 and 1,000 labels, per rule and seed."""
    budgets = (250, 500, 1000)
    found: dict[str, dict[str, Any]] = {}
    for rule in ("random", "uncertainty", "disagreement"):
        for seed in SEEDS:
            started = time.perf_counter()
            rows = run_rounds(ROOT / MNIST_CONFIG, rule, seed, store, None, {})
            at = {str(row["labels"]): row["pref_acc"] for row in rows}
            found.setdefault(rule, {})[str(seed)] = {"pref_acc": {str(b): at.get(str(b)) for b in budgets},
                                                     "seconds": time.perf_counter() - started}
            print(f"{rule} seed {seed}: {found[rule][str(seed)]['pref_acc']}", flush=True)
    medians = {rule: {str(b): statistics.median(run["pref_acc"][str(b)] for run in by_seed.values())
                      for b in budgets} for rule, by_seed in found.items()}
    return {"config": MNIST_CONFIG, "budgets": list(budgets), "seeds": list(SEEDS), "runs": found,
            "median_pref_acc": medians}


def ppo_calls(workdir: Path) -> dict[str, Any]:
    """``online`` with PPO, seeds 0, 1 and 2, each a fresh process: final true return and wall time."""
    from benchmarks.policy_cartpole import run_command

    calls = {}
    for seed in (0, 1, 2):
        folder = workdir / f"seed{seed}"
        folder.mkdir(parents=True)
        arguments = ["online", "--config", str(ROOT / CARTPOLE_CONFIG), "--seed", str(seed)]
        seconds = run_command(arguments, folder, folder / "online.log")
        state = next((folder / "online").glob("*/state.json"))
        rows = json.loads(state.read_text())["rows"]
        calls[str(seed)] = {"seconds": seconds, "labels": rows[-1]["labels"],
                            "final_true_return": rows[-1]["true_return"],
                            "rounds": [[r["labels"], r["pref_acc"], r["true_return"]] for r in rows]}
        print(f"seed {seed}: final true return {rows[-1]['true_return']:.1f}, {rows[-1]['labels']} labels, "
              f"{seconds:.0f} s", flush=True)
    median_return = statistics.median(call["final_true_return"] for call in calls.values())
    # "call_command", not "command": the stamp's "command" is the benchmark's own call.
    return {"call_command": f"python -m ddt_lightning online --config {CARTPOLE_CONFIG} --seed S", "calls": calls,
            "median_final_true_return": median_return,
            "max_call_seconds": max(call["seconds"] for call in calls.values()),
            "max_labels": max(call["labels"] for call in calls.values()),
            "targets": {"median_return_ge_190": median_return >= 190,
                        "each_call_lt_20_min": all(call["seconds"] < 1200 for call in calls.values()),
                        "labels_le_600": all(call["labels"] <= 600 for call in calls.values())}}


def ensemble_cost(repeats: int = 5) -> dict[str, Any]:
    """Seconds to fit K = 5 trees together (and the 6 that `disagreement` fits: the round's tree and 5 bootstrap
    trees) against one tree, with the same code, on 200, 500 and 2,000 CartPole labels and the config's fit
    settings; sizes alternate within each repeat, median of ``repeats``."""
    import torch
    import yaml

    from ddt_lightning.data import GymPreferenceDataModule
    from ddt_lightning.online.ensemble import TreeEnsemble
    from ddt_lightning.online.fitting import FitSettings, bootstrap_weights, fit_ensemble, pair_batch
    from ddt_lightning.tree import SoftDecisionTree

    torch.set_num_threads(1)
    config = yaml.safe_load((ROOT / CARTPOLE_CONFIG).read_text())
    data = GymPreferenceDataModule(**{**config["data"]["init_args"], "num_train_pairs": 2000, "cache_dir": None})
    data.setup("fit")
    settings = FitSettings(**config["fit"])
    template = SoftDecisionTree(input_dim=data.input_dim, **config["reward_net"])
    cases = {}
    for labels in (200, 500, 2000):
        pairs = data.split_pairs("train").select(torch.arange(labels))
        batch = pair_batch(data.trajectories, pairs)
        times: dict[int, list[float]] = {1: [], 5: [], 6: []}
        for repeat in range(repeats):
            for size in (1, 5, 6) if repeat % 2 == 0 else (6, 5, 1):
                generator = torch.Generator().manual_seed(repeat)
                ensemble = TreeEnsemble(template, size, seed=repeat)
                times[size].append(fit_ensemble(ensemble, batch, bootstrap_weights(labels, size, generator),
                                                settings)["seconds"])
        one = statistics.median(times[1])
        cases[str(labels)] = {"one_tree_seconds": one, "five_trees_seconds": statistics.median(times[5]),
                              "six_trees_seconds": statistics.median(times[6]),
                              "five_over_one": statistics.median(times[5]) / one,
                              "six_over_one": statistics.median(times[6]) / one}
    ratio = cases["2000"]["five_over_one"]
    return {"fit_steps": settings.steps, "repeats": repeats, "torch_threads": 1, "cases": cases,
            "five_over_one_at_2000": ratio, "targets": {"five_over_one_le_2": ratio <= 2.0}}


def label_efficiency_figure(section: dict[str, Any], path: Path) -> None:
    """Median held-out pref_acc against labels, one line per rule, as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.4, 4.0), layout="constrained")
    for rule, by_seed in section["runs"].items():
        curves = [run["curve"] for run in by_seed.values()]
        length = min(len(curve) for curve in curves)
        labels = [curves[0][i][0] for i in range(length)]
        medians = [statistics.median(curve[i][1] for curve in curves) for i in range(length)]
        axis.plot(labels, medians, marker="o", markersize=3, label=rule.replace("_", " "))
    axis.axhline(TARGET_ACC, color="grey", linestyle="--", linewidth=1)
    axis.set_xlabel("labels")
    axis.set_ylabel("held-out pref_acc (median of 5 seeds)")
    axis.set_title(f"CartPole: selection rules, {section['labels_per_round']} labels a round")
    axis.legend(fontsize=8)
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: list[str] | None = None) -> int:
    """Run the chosen parts and merge each one's section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", action="append",
                        choices=("label_efficiency", "label_efficiency_fine", "mnist", "ppo", "ensemble_cost"))
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the sections into")
    args = parser.parse_args(argv)
    parts = args.only or ["ensemble_cost", "label_efficiency", "label_efficiency_fine", "mnist", "ppo"]
    command = command_line("benchmarks.online", argv)
    for part in parts:
        with tempfile.TemporaryDirectory(prefix=f"online-{part}-") as folder:
            store = Path(folder)
            if part.startswith("label_efficiency"):
                # The benchmark: 50 labels a round. The fine one, 10 a round to 200, shows the first 50.
                section = label_efficiency(store) if part == "label_efficiency" else \
                    label_efficiency(store, per_round=10, max_labels=200, curve_labels=100)
                if part != "label_efficiency":
                    section.pop("targets")  # the fine runs show the first 50 labels: no target of their own
                label_efficiency_figure(section, FIGURES[part])
                section["figure"] = str(FIGURES[part].relative_to(ROOT))
            elif part == "mnist":
                section = mnist_efficiency(store)
            elif part == "ppo":
                section = ppo_calls(store)
            else:
                section = ensemble_cost()
        write_section(f"online_{part}", section, command, args.results)
        print(f"wrote section online_{part}: {json.dumps(section.get('targets', {}))}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
