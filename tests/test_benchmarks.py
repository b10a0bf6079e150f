"""The benchmark code stays runnable and correct: tiny settings, correctness only, never timing."""

from __future__ import annotations

import json
import math

import pytest
import torch
from conftest import REPO

from benchmarks.kernel import (
    RecursiveReferenceTree, bench_kernel_case, check_match, kernel_inputs, kernel_targets, make_models, matched_mlp,
    parameter_count,
)
from benchmarks.memory import skip_reason
from benchmarks.run import format_table, main
from benchmarks.scaling import growth_exponent
from ddt_lightning.tree import SoftDecisionTree


@pytest.mark.parametrize(("input_dim", "depth"), [(2, 1), (2, 3), (784, 2), (5, 6)])
def test_tree_matches_recursive_reference_with_same_parameters(input_dim: int, depth: int) -> None:
    tree, reference, _ = make_models(input_dim, depth, seed=1)
    x = kernel_inputs(input_dim, 256, seed=2)
    diffs = check_match(tree, reference, x)
    assert max(diffs.values()) <= 1e-5
    # The check has teeth: the rewards vary across states, so equal outputs are not a constant coincidence.
    assert float(reference(x).detach().std()) > 1e-3


def test_reference_computes_the_hand_worked_depth_one_reward() -> None:
    tree = SoftDecisionTree(2, depth=1, reward_values=[0.0, 1.0])
    with torch.no_grad():
        tree.nodes.weight.copy_(torch.tensor([[2.0, 0.0]]))
        tree.nodes.bias.zero_()
        tree.leaf_logits.copy_(torch.tensor([[0.0, 100.0], [100.0, 0.0]]))  # left leaf reward 1, right 0
    reference = RecursiveReferenceTree(2, 1, tree.class_values).load_from(tree)
    x = torch.tensor([[0.5, 3.0], [-1.0, 0.0]])
    expected = torch.sigmoid(torch.tensor([1.0, -2.0]))  # P(left) * 1 + P(right) * 0
    torch.testing.assert_close(reference(x), expected)
    torch.testing.assert_close(tree(x), expected)


def test_check_match_raises_when_the_parameters_differ() -> None:
    tree, reference, _ = make_models(3, 2)
    with torch.no_grad():
        reference.node_layers[1].bias.add_(0.5)
    with pytest.raises(AssertionError, match="tree and recursive reference differ"):
        check_match(tree, reference, kernel_inputs(3, 64))


def test_mlp_has_about_the_trees_parameter_count() -> None:
    for input_dim, depth in ((2, 6), (784, 6), (784, 10)):
        tree = SoftDecisionTree(input_dim, depth)
        tree_params, mlp_params = parameter_count(tree), parameter_count(matched_mlp(tree))
        assert abs(mlp_params - tree_params) <= input_dim + 2  # within one hidden unit


def test_kernel_case_and_targets_have_the_expected_keys() -> None:
    case = bench_kernel_case(2, 2, batch=64, repeats=1)
    assert set(case["states_per_s"]) == {"tree", "reference", "mlp"}
    assert case["speedup_vs_reference"] > 0 and case["max_abs_reward_diff"] <= 1e-5
    targets = kernel_targets([case])
    assert targets["matches_reference_1e-5"] is True
    assert targets["depth6_D784_speedup_ge_6x"] is None  # not measured


def test_growth_exponent_recovers_a_known_power() -> None:
    sizes = [1000, 4000, 16000]
    assert math.isclose(growth_exponent(sizes, [2e-4 * s for s in sizes]), 1.0, abs_tol=1e-9)
    assert math.isclose(growth_exponent(sizes, [3.0 * s**1.5 for s in sizes]), 1.5, abs_tol=1e-9)


def test_format_table_aligns_columns() -> None:
    table = format_table(["a", "long name"], [[1, 0.123456], [None, 12345.0]]).splitlines()
    assert table == ["a  long name", "1      0.123", "-   1.23e+04"]


def test_memory_benchmark_skips_without_its_config(tmp_path) -> None:
    assert "does not exist" in skip_reason(tmp_path / "missing.yaml") or "not in this checkout" in skip_reason(
        tmp_path / "missing.yaml")


def test_run_merges_its_sections_and_keeps_the_others(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr("benchmarks.run.run_kernel", lambda quick, compiled=False: [bench_kernel_case(2, 1, 32, 1)])
    monkeypatch.setattr("benchmarks.run.thread_study", lambda d, depth, batch, repeats: {
        "input_dim": d, "depth": depth, "batch": batch, "median_s_by_threads": {"1": 1.0}})
    output = tmp_path / "results.json"
    output.write_text(json.dumps({"sweep_budget": {"seconds": 225.0}}))
    argv = ["--quick", "--only", "kernel", "memory", "--mnist-config", str(tmp_path / "none.yaml"),
            "--output", str(output)]
    assert main(argv) == 0
    results = json.loads(output.read_text())
    # A section another benchmark wrote survives untouched.
    assert results["sweep_budget"] == {"seconds": 225.0}
    kernel = results["kernel"]
    # Each section carries the command that reruns it, the machine and the date.
    assert kernel["command"] == "python -m benchmarks.run " + " ".join(argv)
    assert {"cpu_count", "torch_version", "torch_threads", "platform"} <= set(kernel["machine"])
    assert kernel["status"] == "measured" and len(kernel["date"]) == 10
    assert kernel["cases"][0]["depth"] == 1
    assert "skipped" in results["memory"]
    assert set(results) == {"sweep_budget", "kernel", "memory"}


def test_peak_rss_sees_a_fresh_allocation_after_a_reset() -> None:
    from benchmarks.memory import peak_rss_mb, reset_peak_rss

    if not reset_peak_rss():
        pytest.skip("no /proc/self/clear_refs here")
    before = peak_rss_mb()
    block = torch.ones(64 * 2**20 // 4)  # 64 MB, touched
    assert peak_rss_mb() - before >= 48
    del block


def test_cartpole_paper_reads_times_and_test_metrics_from_the_run(tmp_path) -> None:
    from mlflow.tracking import MlflowClient

    from benchmarks.cartpole_paper import summarize_run

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    run_id = client.create_run(client.create_experiment("cartpole")).info.run_id
    started = 1_700_000_000.0
    # One val/pref_acc per epoch, logged 10, 12, 14 and 16 s after the process started.
    for epoch, (seconds, accuracy) in enumerate([(10, 0.90), (12, 0.94), (14, 0.96), (16, 0.97)]):
        client.log_metric(run_id, "val/pref_acc", accuracy, timestamp=int(1000 * (started + seconds)), step=epoch)
    for key, value in {"test/pref_acc": 0.972, "test/epic_distance": 0.25, "test/reliance_pole_angle": 0.9,
                       "test/reliance_cart_position": 0.1, "val/loss": 0.3}.items():
        client.log_metric(run_id, key, value)
    client.set_terminated(run_id)

    summary = summarize_run(uri, started, started + 30.0, train_pairs=2000)
    # 0.95 is first reached by the third epoch, 14 s after process start.
    assert summary["seconds_to_val_pref_acc_0.95"] == pytest.approx(14.0)
    assert summary["epochs_to_val_pref_acc_0.95"] == 3
    assert summary["fit_seconds"] == pytest.approx(30.0)
    # Three epochs of 2,000 pairs between the first and the last validation, 6 s apart.
    assert summary["train_pairs_per_s"] == pytest.approx(1000.0)
    assert summary["metrics"] == pytest.approx({"test/pref_acc": 0.972, "test/epic_distance": 0.25,
                                                "test/reliance_pole_angle": 0.9, "test/reliance_cart_position": 0.1})
    assert summary["reliance_ratio"] == pytest.approx(9.0)
    assert summary["best_val_pref_acc"] == pytest.approx(0.97) and summary["epochs"] == 4


@pytest.mark.parametrize("config", ["configs/mnist.yaml", "configs/no_such.yaml"])
def test_cartpole_paper_refuses_a_config_without_gym_data(config, capsys) -> None:
    from benchmarks.cartpole_paper import main as cartpole_paper

    # Its section is named after the config: configs/mnist.yaml would overwrite mnist_paper's mnist_fit.
    with pytest.raises(SystemExit) as exit_info:
        cartpole_paper(["--config", str(REPO / config), "--results", "/nonexistent/results.json"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1].partition(": ")[2] == (
        "error: --config must be a fit config whose data is "
        "ddt_lightning.data.GymPreferenceDataModule (MNIST configs: benchmarks.mnist_paper) but got "
        f"{str(REPO / config)!r}.")


def test_cartpole_paper_counts_training_pairs_from_config_and_flags(tmp_path) -> None:
    from benchmarks.cartpole_paper import train_pairs_of

    config = tmp_path / "config.yaml"
    config.write_text("data:\n  init_args:\n    num_train_pairs: 2000\n")
    assert train_pairs_of(config, []) == 2000
    assert train_pairs_of(config, ["--data.init_args.num_train_pairs=64"]) == 64
    assert train_pairs_of(config, ["--data.num_train_pairs", "32"]) == 32


def test_a_section_holding_a_stamp_key_is_refused():
    from benchmarks.results_store import stamp

    with pytest.raises(ValueError, match=r"^section must hold none of the stamp's keys \(command, code, machine, "
                                         r"date\) but got \['command'\]\.$"):
        stamp({"command": "python -m ddt_lightning online", "calls": {}}, "python -m benchmarks.online")
    stamped = stamp({"calls": {}}, "python -m benchmarks.online")
    assert (stamped["command"], stamped["status"], stamped["calls"]) == ("python -m benchmarks.online", "measured", {})


def test_the_code_version_is_the_commit_and_says_whether_the_code_differs_from_it(tmp_path):
    import subprocess

    from benchmarks.results_store import code_version

    def git(*args: str) -> str:
        return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                              capture_output=True, text=True).stdout.strip()

    assert code_version(tmp_path) is None  # not a git checkout
    (tmp_path / "ddt_lightning").mkdir()
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "ddt_lightning" / "tree.py").write_text("depth = 2\n")
    (tmp_path / "benchmarks" / "results.json").write_text("{}\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "first")
    commit = git("rev-parse", "HEAD")
    assert code_version(tmp_path) == {"commit": commit, "uncommitted_changes": False}
    # A benchmark writing its results is not a change to the code measured.
    (tmp_path / "benchmarks" / "results.json").write_text('{"kernel": {}}\n')
    assert code_version(tmp_path) == {"commit": commit, "uncommitted_changes": False}
    (tmp_path / "ddt_lightning" / "new.py").write_text("")  # a new file of the code, not yet added
    assert code_version(tmp_path) == {"commit": commit, "uncommitted_changes": True}
    (tmp_path / "ddt_lightning" / "new.py").unlink()
    (tmp_path / "ddt_lightning" / "tree.py").write_text("depth = 3\n")
    assert code_version(tmp_path) == {"commit": commit, "uncommitted_changes": True}


def test_only_the_recorded_paper_config_replaces_the_readme_tree_figure() -> None:
    from benchmarks.cartpole_paper import PAPER_CONFIG, draws_docs_figure
    from benchmarks.results_store import RESULTS_PATH

    paper = REPO / PAPER_CONFIG
    assert draws_docs_figure(paper, [], str(RESULTS_PATH))
    assert not draws_docs_figure(paper, ["--trainer.max_epochs", "1"], str(RESULTS_PATH))  # a variant
    assert not draws_docs_figure(paper, [], "/tmp/scratch.json")  # a scratch record
    assert not draws_docs_figure(REPO / "configs" / "cartpole_mlp.yaml", [], str(RESULTS_PATH))


def test_pixel_toggle_benchmark_refuses_a_checkpoint_that_is_not_one_in_one_line(tmp_path, capsys) -> None:
    from benchmarks.mnist01_pixel_toggle import main as pixel_toggle

    ckpt = tmp_path / "notes.ckpt"
    ckpt.write_text("not a checkpoint\n")
    assert pixel_toggle(["--ckpt", str(ckpt), "--results", str(tmp_path / "results.json")]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("error: --ckpt must be ") and str(ckpt) in line
    assert not (tmp_path / "results.json").exists()
