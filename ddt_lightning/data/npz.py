"""The ``.npz`` preference file: how user-provided (e.g. human) labels come in, and how generated sets are saved.

Keys (``N`` trajectories of padded length ``T``, ``M`` pairs):

- ``obs`` ``[N, T, *state_shape]`` float, the per-step states; or instead
  ``states`` ``[S, *state_shape]`` with ``state_index`` ``[N, T]`` int (states stored once).
- ``lengths`` ``[N]`` int, optional (default ``T``).
- ``reward`` ``[N, T]`` float, optional per-step true reward (enables Spearman metrics).
- ``pairs`` ``[M, 2]`` int, the trajectory of each side.
- ``starts`` ``[M, 2]`` int, optional snippet starts (default 0).
- ``snippet_lengths`` ``[M, 2]`` int, optional (default: to the end of the trajectory).
- ``labels`` ``[M]`` float in [0, 1], the probability that side 0 is preferred; 0.5 is a tie.
- ``split`` ``[N]`` int in {0: train, 1: val, 2: test}, optional.
- ``feature_names`` ``[F]`` str, optional.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import torch

from ddt_lightning.checks import ConfigError, relative_path_note, require, require_all
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet


def trajectory_arrays(trajectories: TrajectorySet) -> dict[str, np.ndarray]:
    """The file's trajectory arrays: ``states``, ``state_index``, ``lengths`` and, when known, ``reward`` and
    ``feature_names``."""
    arrays = {"states": trajectories.states.numpy(), "state_index": trajectories.state_index.numpy(),
              "lengths": trajectories.lengths.numpy()}
    if trajectories.true_rewards is not None:
        arrays["reward"] = trajectories.true_rewards.numpy()
    if trajectories.feature_names:
        arrays["feature_names"] = np.array(trajectories.feature_names, dtype=str)
    return arrays


def save_preferences_npz(
    path: str | Path, trajectories: TrajectorySet, pairs: PreferencePairs, split: torch.Tensor | None = None
) -> None:
    """Write trajectories, pairs and labels (and the trajectory split) to one ``.npz`` file."""
    arrays = {**trajectory_arrays(trajectories), "pairs": pairs.trajectory.numpy(), "starts": pairs.start.numpy(),
              "snippet_lengths": pairs.length.numpy(), "labels": pairs.labels.numpy()}
    if split is not None:
        arrays["split"] = split.numpy()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Write beside and rename, so a crash never leaves a truncated cache file behind; the pid keeps
    # processes that build the same cache at once (parallel sweep workers) off each other's partial file.
    partial = path.with_name(f"{path.name}.{os.getpid()}.partial.npz")
    np.savez(partial, **arrays)
    partial.replace(path)


def load_preferences_npz(path: str | Path) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor | None]:
    """Read and check a preference file; returns trajectories, pairs and the optional split ``[N]``.

    Raises:
        ValueError: naming the first missing, malformed or mismatched array.
    """
    path = Path(path)
    require(path.is_file(), "path", f"an existing .npz file{relative_path_note(path)}", str(path))
    # np.load reads any file that is not a zip (or .npy) archive as a pickle, and refuses it as one.
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"path must be a readable .npz preference file but got {str(path)!r} (not a zip archive, "
                          "which an .npz file is).")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as error:
        raise ConfigError(f"path must be a readable .npz preference file but got {str(path)!r} ({error}).") from None
    for key in ("pairs", "labels"):
        require(key in arrays, f"{path.name}", f"an .npz file with a '{key}' array", sorted(arrays))
    require("obs" in arrays or {"states", "state_index"} <= set(arrays), f"{path.name}",
            "an .npz file with 'obs' (or 'states' and 'state_index')", sorted(arrays))

    def tensor(key: str, kind: str) -> torch.Tensor:
        value = arrays[key]
        numeric = np.issubdtype(value.dtype, np.integer) if kind == "int" else np.issubdtype(value.dtype, np.number)
        require(numeric and value.dtype != np.bool_, key, "an integer array" if kind == "int" else "a numeric array",
                str(value.dtype))
        return torch.from_numpy(np.ascontiguousarray(value)).long() if kind == "int" else torch.from_numpy(
            np.ascontiguousarray(value, dtype=np.float32)
        )

    names = tuple(str(n) for n in arrays["feature_names"]) if "feature_names" in arrays else ()
    if "obs" in arrays:
        obs = tensor("obs", "float")
        require(obs.dim() >= 3, "obs", "an array [N, T, *state_shape]", tuple(obs.shape))
        states, state_index = obs.reshape(-1, *obs.shape[2:]), torch.arange(obs.shape[0] * obs.shape[1]).reshape(
            obs.shape[:2]
        )
    else:
        states, state_index = tensor("states", "float"), tensor("state_index", "int")
        require(state_index.dim() == 2, "state_index", "an array [N, T]", tuple(state_index.shape))
    num_trajectories, horizon = state_index.shape
    lengths = tensor("lengths", "int") if "lengths" in arrays else torch.full((num_trajectories,), horizon)
    rewards = tensor("reward", "float") if "reward" in arrays else None
    if rewards is not None:
        require(tuple(rewards.shape) == (num_trajectories, horizon), "reward",
                f"an array of shape ({num_trajectories}, {horizon}) like obs", tuple(rewards.shape))
        rewards = torch.where(torch.arange(horizon) < lengths[:, None], rewards, 0.0)
    trajectories = TrajectorySet(states, state_index, lengths, rewards, names)

    trajectory = tensor("pairs", "int")
    require(trajectory.dim() == 2 and trajectory.shape[1] == 2, "pairs", "an array [M, 2]", tuple(trajectory.shape))
    labels = tensor("labels", "float")
    require(tuple(labels.shape) == (trajectory.shape[0],), "labels", f"an array [M] with M={trajectory.shape[0]}",
            tuple(labels.shape))
    start = tensor("starts", "int") if "starts" in arrays else torch.zeros_like(trajectory)
    require(start.shape == trajectory.shape, "starts", "an array [M, 2] like pairs", tuple(start.shape))
    require_all((trajectory >= 0) & (trajectory < num_trajectories), trajectory, "pairs",
                f"trajectory ids in [0, {num_trajectories})")
    if "snippet_lengths" in arrays:
        length = tensor("snippet_lengths", "int")
        require(length.shape == trajectory.shape, "snippet_lengths", "an array [M, 2] like pairs", tuple(length.shape))
    else:
        length = lengths[trajectory] - start
    pairs = PreferencePairs(trajectory, start, length, labels)
    pairs.check_within(trajectories)

    split = None
    if "split" in arrays:
        split = tensor("split", "int")
        require(tuple(split.shape) == (num_trajectories,), "split", f"an array [N] with N={num_trajectories}",
                tuple(split.shape))
        require(bool(((split >= 0) & (split <= 2)).all()), "split", "0 (train), 1 (val) or 2 (test)",
                sorted(set(split.tolist())))
    return trajectories, pairs, split
