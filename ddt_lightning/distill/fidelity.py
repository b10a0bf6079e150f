"""How closely the student follows the teacher on held-out data, and how often a reward orders the test pairs right."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from ddt_lightning.diagnostics.alignment import held_out_returns, pair_accuracy, test_pair_batch
from ddt_lightning.diagnostics.epic import StateReward, epic_distance
from ddt_lightning.diagnostics.held_out import HeldOutData
from ddt_lightning.metrics import pearson, spearman
from ddt_lightning.reward_nets import RewardNet


@dataclass(frozen=True)
class Fidelity:
    """The student against the teacher on the held-out (test) split.

    Attributes:
        pearson: Pearson correlation of their per-state rewards over the held-out states.
        spearman: Spearman correlation of their returns of the held-out trajectories.
        epic_distance: EPIC distance of their rewards over the held-out transitions (coverage: the held-out
            states), 0 for rewards equal up to a positive affine change and shaping, 1 for opposite ones.
    """

    pearson: float
    spearman: float
    epic_distance: float

    def metrics(self, prefix: str = "distill/") -> dict[str, float]:
        """As metrics: ``distill/pearson``, ``distill/spearman``, ``distill/epic_distance``."""
        return {f"{prefix}{key}": value for key, value in asdict(self).items()}


@torch.no_grad()
def fidelity(student: RewardNet, teacher: RewardNet, data: HeldOutData, gamma: float = 0.99) -> Fidelity:
    """The student's :class:`Fidelity` to the teacher on ``data``'s held-out split (soft rewards of both)."""
    flat = data.trajectories.states.flatten(1)
    states = flat[data.test_states]
    student_returns, teacher_returns = held_out_returns(student, data)[0], held_out_returns(teacher, data)[0]
    # Both rewards are functions of the state, looked up by state id; EPIC canonicalises them in closed form.
    student_of_ids = StateReward(lambda ids: student(flat[ids]))
    teacher_of_ids = StateReward(lambda ids: teacher(flat[ids]))
    epic = epic_distance(student_of_ids, teacher_of_ids, data.transitions[:, 0], data.transitions[:, 1],
                         data.test_states, gamma)
    return Fidelity(pearson(student(states), teacher(states)), spearman(student_returns, teacher_returns), epic)


def held_out_pref_acc(net: RewardNet, data: HeldOutData) -> float:
    """The share of the held-out (test) pairs whose true label ``net``'s soft returns agree with (ties left out)."""
    return pair_accuracy(net, test_pair_batch(data))
