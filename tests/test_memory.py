"""The memory probe reads MemAvailable and the cgroup limit; trees and training too big for memory fail in one line,
before allocating."""

import resource
import subprocess
import sys

import lightning.pytorch as pl
import pytest
import torch

from ddt_lightning import memory
from ddt_lightning.checks import ConfigError
from ddt_lightning.memory import available_memory_bytes, format_bytes
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.tree import SoftDecisionTree

GiB = 2**30


def write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize(("v2", "v1", "expected"), [
    (None, None, 3 * GiB),                         # no cgroup files: MemAvailable alone
    ("max\n", None, 3 * GiB),                      # cgroup v2 without a limit
    (f"{GiB}\n", None, GiB),                       # a v2 limit below MemAvailable wins
    (None, "9223372036854771712\n", 3 * GiB),      # cgroup v1's "no limit" is a huge number
    (None, f"{2 * GiB}\n", 2 * GiB),               # a v1 limit below MemAvailable wins
    (f"{8 * GiB}\n", None, 3 * GiB),               # a limit above MemAvailable does not
])
def test_available_memory_is_the_smaller_of_mem_available_and_the_cgroup_limit(tmp_path, v2, v1, expected):
    meminfo = write(tmp_path / "meminfo", f"MemTotal:  16000000 kB\nMemFree:  100 kB\nMemAvailable: {3 * 2**20} kB\n")
    limits = tuple(write(tmp_path / name, text) if text is not None else tmp_path / f"missing_{name}"
                   for name, text in (("memory.max", v2), ("memory.limit_in_bytes", v1)))
    assert available_memory_bytes(meminfo, limits) == expected


def test_nothing_readable_means_nothing_is_known(tmp_path):
    assert available_memory_bytes(tmp_path / "no_meminfo", (tmp_path / "no_cgroup",)) is None
    assert available_memory_bytes(tmp_path / "no_meminfo", (write(tmp_path / "limit", f"{GiB}\n"),)) == GiB


def test_this_machine_reports_some_memory():
    assert available_memory_bytes() > 0  # Linux: /proc/meminfo is always there


@pytest.mark.parametrize(("count", "text"), [(512, "512 B"), (1536, "1.5 KiB"), (5 * 2**30 + 2**29, "5.5 GiB"),
                                              (2**40 * 1234, "1,234 TiB"), (2**1100, f"{2**1060:,} TiB")])
def test_format_bytes(count, text):
    assert format_bytes(count) == text


@pytest.fixture
def eight_gib_free(monkeypatch):
    monkeypatch.setattr(memory, "available_memory_bytes", lambda *args: 8 * GiB)


def test_a_tree_too_deep_for_memory_fails_before_allocating(eight_gib_free):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # Depth 30 over 2 inputs: (2^30 - 1) nodes x (2 weights + bias) + 2^31 leaf logits + buffers and temporaries.
    internal, leaves = 2**30 - 1, 2**30
    expected = 4 * (internal * 3 + leaves * 2 + 1 + internal + 2 + 1 + 3 * internal + leaves * 2)
    assert format_bytes(expected) == "44.0 GiB"
    with pytest.raises(ConfigError, match=r"^depth must be small enough to fit in memory \(a depth-30 tree over "
                                          r"input size 2 needs 44\.0 GiB for its parameters; 8\.0 GiB available\) "
                                          r"but got 30\.$"):
        SoftDecisionTree(2, depth=30)
    # Nothing of the 44 GiB was touched (ru_maxrss is in KiB).
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 2**20


def test_training_that_would_not_fit_fails_in_setup_before_any_step(tmp_path, monkeypatch, tiny_cartpole):
    monkeypatch.setattr(memory, "available_memory_bytes", lambda *args: 2**20)  # 1 MiB
    data = tiny_cartpole.data(horizon=20, batch_size=16)  # 5-step snippets
    tree = SoftDecisionTree(data.input_dim, depth=6)
    model = DDTRewardModel(tree)
    trainer = pl.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                         enable_model_summary=False, accelerator="cpu", default_root_dir=tmp_path)
    with pytest.raises(ConfigError) as raised:
        trainer.fit(model, datamodule=data)
    assert trainer.global_step == 0
    message = str(raised.value)
    # A training batch: 16 pairs x 2 snippets x 5 steps; an eval batch: 512 (the default) x max(2 x 5, 20) steps.
    assert message.startswith("reward_net must be small enough to fit in memory (training it needs ")
    assert "for gradients and Adam state + " in message
    assert "for a training batch of 160 states + " in message
    assert "for an eval batch of 10,240 states (data.eval_batch_size); 1.0 MiB available) but got " in message
    assert message.endswith(f"but got SoftDecisionTree(input_dim={data.input_dim}, depth=6, num_classes=2, "
                            "reward_range=(0.0, 1.0), reward_values=None, beta=1.0, learn_beta=False).")
    # Gradients and Adam: 3 copies of the 63 x (D + 1) node weights and the 64 x 2 leaf logits, 4 bytes each.
    assert f"{format_bytes(12 * (63 * (data.input_dim + 1) + 64 * 2))} for gradients" in message


MEASURE = """
import resource, sys, torch
from ddt_lightning.tree import SoftDecisionTree
torch.set_num_threads(1)
training, depth, states = sys.argv[1] == "train", int(sys.argv[2]), int(sys.argv[3])
tree = SoftDecisionTree(2, depth, learn_beta=True)
x = torch.randn(states, 2)
tree(x[:4]).sum().backward()  # warm up the allocator and autograd
tree.zero_grad()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
if training:
    tree(x).sum().backward()
else:
    with torch.no_grad():
        tree(x), tree.hard_reward(x)
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before), tree.activation_bytes(states, training))
"""


@pytest.mark.slow
@pytest.mark.parametrize("training", [True, False], ids=["train", "eval"])
def test_the_activation_estimate_covers_the_measured_peak(training):
    # Depth 15 over 1,280 states: one [states, nodes] float tensor is 168 MB, far above allocator noise.
    result = subprocess.run([sys.executable, "-c", MEASURE, "train" if training else "eval", "15", "1280"],
                            capture_output=True, text=True, timeout=300, check=True)
    measured, estimated = (int(value) for value in result.stdout.split())
    # The estimate must cover the measured peak. Peak RSS above the warm-up varies with how the allocator reuses
    # freed pages (from 2.5x to 20x below the estimate seen), so the upper bound is hand-computed instead: at most
    # 8 float tensors of [states, internal nodes] (depth 15: 32,767 nodes), 168 MB each.
    one_tensor = 1280 * (2**15 - 1) * 4
    assert measured <= estimated <= 8 * one_tensor


def test_on_a_cuda_device_the_free_device_memory_counts(monkeypatch):
    # mem_get_info is (free, total); no GPU is needed to check how the answer is used.
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda device: (5 * GiB, 80 * GiB))
    needed = {"parameters": 4 * GiB, "gradients and Adam state": 2 * GiB}
    with pytest.raises(ConfigError, match=r"^reward_net must be small enough to fit in memory \(training it needs "
                                          r"6\.0 GiB = 4\.0 GiB for parameters \+ 2\.0 GiB for gradients and Adam "
                                          r"state; 5\.0 GiB available on cuda:0\) but got Net\(\)\.$"):
        memory.require_memory(needed, "reward_net", "training it", "Net()", torch.device("cuda", 0))
    memory.require_memory({"parameters": 4 * GiB}, "reward_net", "training it", "Net()", torch.device("cuda", 0))


def test_the_estimate_counts_parameters_off_the_cpu_and_the_balance_penalty_in_training(tiny_cartpole):
    from types import SimpleNamespace

    data = tiny_cartpole.data()
    plain = DDTRewardModel(SoftDecisionTree(2, depth=3))
    penalised = DDTRewardModel(SoftDecisionTree(2, depth=3), balance_penalty=0.1)
    for model in (plain, penalised):
        model.trainer = SimpleNamespace(datamodule=data)  # what _memory_needed reads of the trainer
    net = plain.reward_net
    # On the CPU the parameters are allocated already; on a GPU they are still to be copied there.
    assert "parameters" not in plain._memory_needed("fit", torch.device("cpu"))
    floats = sum(t.numel() for t in (*net.parameters(), *net.buffers()))
    assert plain._memory_needed("test", torch.device("cuda", 0))["parameters"] == 4 * floats
    (batch_key,) = [key for key in plain._memory_needed("fit", torch.device("cpu")) if key.startswith("a training")]
    train_states = int(batch_key.split()[4].replace(",", ""))  # "a training batch of 1,234 states"
    extra = (penalised._memory_needed("fit", torch.device("cpu"))[batch_key]
             - plain._memory_needed("fit", torch.device("cpu"))[batch_key])
    assert extra == net.balance_penalty_bytes(train_states) > 0
