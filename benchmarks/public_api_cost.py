"""CartPole training pairs/s of this checkout against another checkout, side by side (interleaved rounds).

    git worktree add ../ddt-first-release aa0e8bb     # the first release: hand-written optimizer step, __setattr__
    python -m benchmarks.public_api_cost --baseline ../ddt-first-release [--rounds 5]

Each round runs ``benchmarks.training.lightning_pairs_per_s`` on ``configs/cartpole.yaml`` (3 epochs, no validation,
the first epoch dropped) in a fresh process of each checkout, one after the other, so a change in machine load hits
both alike. The medians and their ratio are merged into ``benchmarks/results.json`` as ``training_public_api_cost``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from benchmarks.results_store import command_line, write_section

ROOT = Path(__file__).resolve().parent.parent
MEASURE = ("import logging; logging.getLogger('lightning.pytorch').setLevel(logging.ERROR); "
           "from benchmarks.training import lightning_pairs_per_s; "
           "print('PAIRS_PER_S', lightning_pairs_per_s('configs/cartpole.yaml'))")


def pairs_per_s(tree: Path, store: Path) -> float:
    """One measurement in a fresh process whose imports come from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", MLFLOW_TRACKING_URI=f"sqlite:///{store}")
    result = subprocess.run([sys.executable, "-c", MEASURE], cwd=tree, env=env, capture_output=True, text=True,
                            check=False)
    lines = [line for line in result.stdout.splitlines() if line.startswith("PAIRS_PER_S")]
    if result.returncode != 0 or not lines:
        raise RuntimeError(f"measuring in {tree} failed:\n{result.stderr[-2000:]}")
    return float(lines[-1].split()[1])


def main(argv: list[str] | None = None) -> int:
    """Interleave the two checkouts' measurements and merge the section."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, type=Path, help="the other checkout (e.g. the first release)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--store", type=Path, default=Path("/tmp/ddt-public-api-cost.db"), help="scratch MLflow store")
    args = parser.parse_args(argv)
    trees = {"baseline": args.baseline.resolve(), "this_checkout": ROOT}
    rounds: dict[str, list[float]] = {name: [] for name in trees}
    for number in range(args.rounds):
        for name, tree in trees.items():
            rounds[name].append(pairs_per_s(tree, args.store))
            print(f"round {number}: {name} {rounds[name][-1]:,.0f} pairs/s", flush=True)
    medians = {name: statistics.median(values) for name, values in rounds.items()}
    ratio = medians["this_checkout"] / medians["baseline"]
    print(f"median: this checkout {medians['this_checkout']:,.0f}, baseline {medians['baseline']:,.0f} pairs/s; "
          f"ratio {ratio:.3f}")
    write_section("training_public_api_cost", {
        "baseline": str(args.baseline), "config": "configs/cartpole.yaml", "rounds": rounds,
        "pairs_per_s": medians["this_checkout"], "baseline_pairs_per_s": medians["baseline"],
        "ratio_to_baseline": ratio,
    }, command_line("benchmarks.public_api_cost", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
