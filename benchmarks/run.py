"""Run the benchmarks, print a table per benchmark and merge each into ``benchmarks/results.json``.

    python -m benchmarks.run [--quick] [--only kernel training scaling memory]

Every comparison is measured side by side in this one process (interleaved where it can be) and quoted
as a median over repeats and as a ratio, because the machines these run on are shared and noisy. Each part
writes its own section (``kernel``, ``training``, ``scaling``, ``memory``) as soon as it finishes, with the
command, commit, machine and date; the file's other sections stay as they are.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from benchmarks.kernel import kernel_targets, run_kernel, thread_study
from benchmarks.memory import run_memory
from benchmarks.results_store import command_line, write_section
from benchmarks.scaling import run_scaling
from benchmarks.training import run_training, torch_threads
from ddt_lightning import quiet

SECTIONS = ("kernel", "training", "scaling", "memory")


def format_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain-text table with right-aligned columns; floats get 3 significant digits."""
    def cell(value: object) -> str:
        if isinstance(value, float):
            return f"{value:.3g}"
        return "-" if value is None else str(value)

    cells = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


def kernel_table(cases: list[dict]) -> str:
    """States/s of tree, reference and MLP, and the two ratios, one row per (D, depth)."""
    has_compiled = any("compiled_speedup" in c for c in cases)
    headers = ["D", "depth", "tree st/s", "reference st/s", "mlp st/s", "tree/ref", "tree time/mlp time", "max diff"]
    if has_compiled:
        headers.append("compiled/eager")
    rows = []
    for c in cases:
        rates = c["states_per_s"]
        row = [c["input_dim"], c["depth"], rates["tree"], rates["reference"], rates["mlp"],
               c["speedup_vs_reference"], c["slowdown_vs_mlp"],
               max(c["max_abs_reward_diff"], c["max_rel_node_grad_diff"], c["max_rel_leaf_grad_diff"])]
        if has_compiled:
            row.append(c.get("compiled_speedup"))
        rows.append(row)
    return format_table(headers, rows)


def training_table(result: dict) -> str:
    """One row of training throughput, time to accuracy and the step split."""
    headers = ["config", "pairs/s", "batch-1 pairs/s", "speed-up", "speed-up (batching only)", "s to 0.95",
               "epochs to 0.95", "data %", "compute %", "framework %"]
    row = [Path(result["config"]).name, result["pairs_per_s"], result["batch1_pairs_per_s"],
           result["speedup_vs_batch1"], result["speedup_vs_batch1_whole_batch_gather"],
           result["seconds_to_val_acc_0.95"], result["epochs_to_val_acc_0.95"],
           100 * result["data_fraction_of_step"], 100 * result["compute_fraction_of_step"],
           100 * result["framework_fraction_of_step"]]
    return format_table(headers, [row])


def scaling_table(result: dict) -> str:
    """Epoch seconds against pairs and against depth, with the fitted exponents."""
    pairs = format_table(["pairs", "epoch s"], [[r["pairs"], r["epoch_seconds"]] for r in result["by_pairs"]])
    depth = format_table(["depth", "epoch s"], [[r["depth"], r["epoch_seconds"]] for r in result["by_depth"]])
    return (f"{pairs}\nexponent in pairs: {result['pairs_exponent']:.2f}\n{depth}\n"
            f"exponent in leaves (2^depth): {result['depth_exponent_in_leaves']:.2f}")


def quiet_lightning() -> None:
    """Keep Lightning's per-fit banners and known third-party warnings out of the tables."""
    quiet.fit_console()
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)


def main(argv: list[str] | None = None) -> int:
    """Run the chosen benchmarks, merging each one's section into the results file."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer settings and repeats (under 2 minutes)")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS), help="benchmarks to run")
    parser.add_argument("--cartpole-config", default="configs/cartpole.yaml")
    parser.add_argument("--mnist-config", default="configs/mnist.yaml")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile on the tree (kernel)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(),
                        help="torch intra-op threads for the kernel benchmark (default: torch's, one per core; "
                        "use 1 on a shared, loaded machine). Training uses its config's TorchThreads.")
    parser.add_argument("--output", default=None, help="results file (default benchmarks/results.json; "
                        "benchmarks/results-quick.json with --quick)")
    args = parser.parse_args(argv)
    quiet_lightning()
    output = Path(args.output or ("benchmarks/results-quick.json" if args.quick else "benchmarks/results.json"))
    command = command_line("benchmarks.run", argv)
    started = time.perf_counter()

    def record(name: str, section: dict, part_started: float) -> None:
        write_section(name, {"quick": args.quick, **section, "seconds": time.perf_counter() - part_started},
                      command, output)

    if "kernel" in args.only:
        part_started = time.perf_counter()
        with torch_threads(args.threads):
            cases = run_kernel(args.quick, compiled=args.compile)
        threads = [thread_study(d, 6, 4096, 3 if args.quick else 11) for d in (2, 784)]
        kernel = {"threads": args.threads, "cases": cases, "targets": kernel_targets(cases), "thread_study": threads}
        record("kernel", kernel, part_started)
        print(f"\n== Kernel: forward + backward states/s, batch 4096, {args.threads} thread(s) ==")
        print(kernel_table(cases))
        print("targets:", json.dumps(kernel["targets"]))
        print("tree fwd+bwd ms at depth 6 by threads:", "; ".join(
            f"D={t['input_dim']}: " + ", ".join(f"{n}: {1e3 * s:.2f}" for n, s in t["median_s_by_threads"].items())
            for t in threads))

    if "training" in args.only:
        part_started = time.perf_counter()
        training: dict = {}
        for name, config in (("cartpole", args.cartpole_config), ("mnist", args.mnist_config)):
            if args.quick and name == "mnist":
                training[name] = {"skipped": "not in --quick (run the full benchmark)"}
                print(f"\n== Training: {name} skipped in --quick ==")
                continue
            if not Path(config).is_file():
                training[name] = {"skipped": f"{config} does not exist"}
                print(f"\n== Training: {name} skipped: {config} does not exist ==")
                continue
            result = run_training(config, args.quick)
            training[name] = result
            print(f"\n== Training: {name} ==")
            print(training_table(result))
        record("training", training, part_started)

    if "scaling" in args.only:
        part_started = time.perf_counter()
        scaling = run_scaling(args.cartpole_config, args.quick)  # threads: the config's
        record("scaling", scaling, part_started)
        print("\n== Scaling: CartPole training seconds per epoch ==")
        print(scaling_table(scaling))

    if "memory" in args.only:
        part_started = time.perf_counter()
        memory = {"skipped": "not in --quick"} if args.quick else run_memory(args.mnist_config)
        record("memory", memory, part_started)
        print("\n== Memory: MNIST 10,000-pair build and one epoch ==")
        if "skipped" in memory:
            print("skipped:", memory["skipped"])
        else:
            print(format_table(["stage", "peak RSS MB"], [[k.removeprefix("peak_rss_mb_"), v] for k, v in
                                                          memory.items() if k.startswith("peak_rss_mb_")]))

    print(f"\nmerged {', '.join(args.only)} into {output} ({time.perf_counter() - started:.0f} s, "
          f"torch {torch.__version__})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
