"""Readable deep trees, measured on recorded fits: the effective tree of a depth-4 CartPole tree and of a depth-4
MNIST ten-digit tree (plain, with the balance penalty, and with the penalty and a learned beta), the MNIST routing
tables, and whether any node's pixel-toggle map is blank.

    python -m benchmarks.readable_trees [--only cartpole|mnist|mnist_balanced|mnist_balanced_learned_beta]

Each part fits its config (CPU) in a fresh working folder with ``--model.reward_net.init_args.depth 4`` and its own
flags (``PART_FLAGS``), then runs ``ddt-lightning explain`` on the best checkpoint and reads
``alignment/report.json``. The ``mnist`` and ``mnist_balanced`` parts also copy their routing table and
pixel-toggle figure into ``docs/``. The result is merged into ``benchmarks/results.json`` as the section
``readable_trees``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from benchmarks.policy_cartpole import ROOT, fit_reward, run_command
from benchmarks.results_store import RESULTS_PATH, call_record, command_line, merge_section, stamp

PARTS = {"cartpole": "configs/cartpole.yaml", "mnist": "configs/mnist_digits.yaml",
         "mnist_balanced": "configs/mnist_digits.yaml", "mnist_balanced_learned_beta": "configs/mnist_digits.yaml"}
# Flags beyond depth 4. Frosst & Hinton's balance penalty keeps every node splitting its states, where the plain
# fit leaves a node sending all of them one way (a node with no pixel a toggle can flip). The learned-beta part
# (as the CartPole config has) tests whether a tree free to set its own routing sharpness would sharpen it, so that
# its hard reading follows its soft one; the results page has what it did.
BALANCED = ["--model.balance_penalty", "0.01"]
PART_FLAGS = {"mnist_balanced": BALANCED,
              "mnist_balanced_learned_beta": [*BALANCED, "--model.reward_net.init_args.learn_beta", "true"]}
DOCS_FIGURES = {"figures/routing_table.png": "docs/{part}-routing-table.png",
                "figures/pixel_toggle.png": "docs/{part}-pixel-toggle.png"}
DOCS_FIGURE_PARTS = ("mnist", "mnist_balanced")  # the parts whose figures docs/diagnostics.md shows


def toggle_maxima(checkpoint: Path) -> list[float]:
    """Each node's largest |Δp| in the pixel-toggle maps that ``explain`` draws (around its boundary images)."""
    from ddt_lightning.diagnostics.held_out import held_out_data
    from ddt_lightning.diagnostics.node_maps import boundary_pixel_toggle_maps
    from ddt_lightning.reward import load_reward

    reward = load_reward(checkpoint)
    data = reward.data_module()
    data.setup("fit")
    held = held_out_data(data)
    train = held.trajectories.states[held.train_states]
    maps = boundary_pixel_toggle_maps(reward.net, train, on_value=float(train.max()), off_value=float(train.min()))
    return maps.flatten(1).abs().max(1).values.tolist()


def kept_nodes(part: dict[str, Any]) -> list[int]:
    """The node ids of a ``tree_effective.json`` structure."""
    if "node" not in part:
        return []
    return sorted([part["node"], *kept_nodes(part["left"]), *kept_nodes(part["right"])])


def measure(part: str, workdir: Path) -> dict[str, Any]:
    """Fit, explain and read the effective tree of one part."""
    config = PARTS[part]
    extra = ["--model.reward_net.init_args.depth", "4", *PART_FLAGS.get(part, [])]
    if part.startswith("mnist"):
        root = (ROOT / yaml.safe_load((ROOT / config).read_text())["data"]["init_args"]["root"]).resolve()
        extra.append(f"--data.init_args.root={root}")
    checkpoint = fit_reward(config, workdir, extra)
    out = workdir / f"explain-{part}"
    seconds = run_command(["explain", "--ckpt", str(checkpoint), "--out", str(out)], workdir,
                          workdir / f"explain-{part}.log")
    report = json.loads((out / "alignment" / "report.json").read_text())
    effective = report["effective_tree"]
    result = {"config": config, "depth": 4, "flags": PART_FLAGS.get(part, []), "explain_seconds": seconds,
              "effective": effective,
              "test_pref_acc": report["pref_acc"]["soft"], "test_pref_acc_hard": report["pref_acc"]["hard"],
              "tree_txt": (out / "tree.txt").read_text()}
    # The effective tree's accuracy is its hard output's: against the full tree's hard output (like for like), and,
    # reported beside it, against the full tree's soft test/pref_acc.
    result["pref_acc_gap_to_full_hard"] = abs(effective["pref_acc_effective"] - effective["pref_acc_full_hard"])
    result["pref_acc_gap_to_full_soft"] = abs(effective["pref_acc_effective"] - result["test_pref_acc"])
    # And the effective tree's soft reading against the full tree's (not a target: the issue reads the hard one).
    result["pref_acc_soft_gap_to_full_soft"] = abs(effective["pref_acc_effective_soft"] - result["test_pref_acc"])
    kept = kept_nodes(json.loads((out / "tree_effective.json").read_text())["root"])
    result["kept_nodes"] = kept
    if part.startswith("mnist"):
        maxima = toggle_maxima(checkpoint)
        result["toggle_max_abs_dp"] = maxima
        result["blank_toggle_maps"] = sum(value < 0.01 for value in maxima)
        result["blank_toggle_maps_of_kept_nodes"] = sum(maxima[node] < 0.01 for node in kept)
        for figure, destination in DOCS_FIGURES.items() if part in DOCS_FIGURE_PARTS else ():
            shutil.copy(out / figure, ROOT / destination.format(part=part.replace("_", "-")))
    else:
        shutil.copy(out / "figures" / "reward_maps.png", ROOT / "docs" / "cartpole-depth4-reward-maps.png")
    return result


def main(argv: list[str] | None = None) -> int:
    """Run the parts and merge them into the section ``readable_trees``."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(PARTS), action="append")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    existing = json.loads(Path(args.results).read_text()).get("readable_trees", {}) if Path(args.results).is_file() \
        else {}
    section = {key: value for key, value in existing.items() if key in PARTS}
    command = command_line("benchmarks.readable_trees", argv)
    for part in args.only or list(PARTS):
        with tempfile.TemporaryDirectory(prefix=f"readable-{part}-") as folder:
            section[part] = measure(part, Path(folder))
        # A part rerun with --only keeps the others' numbers, so each part says which call measured it, and when.
        section[part]["measured_by"] = call_record(command)
        print(f"{part}: {section[part]['effective']['sentence']}; pref_acc {section[part]['test_pref_acc']:.3f} "
              f"full, {section[part]['effective']['pref_acc_effective']:.3f} effective", flush=True)
    cartpole = section.get("cartpole", {})
    section["targets"] = {
        "cartpole_effective_le_7_nodes": cartpole.get("effective", {}).get("effective_internal_nodes", 99) <= 7,
        "cartpole_agreement_ge_0.99": cartpole.get("effective", {}).get("hard_agreement", 0) >= 0.99}
    for part in (name for name in PARTS if name.startswith("mnist")):
        result = section.get(part, {})
        section["targets"].update({
            f"{part}_pref_acc_within_0.005_of_full_hard": result.get("pref_acc_gap_to_full_hard", 1) <= 0.005,
            f"{part}_pref_acc_within_0.005_of_full_soft": result.get("pref_acc_gap_to_full_soft", 1) <= 0.005,
            f"{part}_no_blank_toggle_map": result.get("blank_toggle_maps", 1) == 0})
    merge_section(args.results, "readable_trees", stamp(section, command))
    print(f"targets: {section['targets']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
