"""Reading MNIST through torchvision, once, into plain tensors (no per-sample PIL transforms)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import torch
from torchvision.datasets import MNIST

from ddt_lightning.checks import first_line, relative_path_note, require

RAW_FILES = ("train-images-idx3-ubyte", "train-labels-idx1-ubyte", "t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte")


def load_mnist(root: str | Path, train: bool, download: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Images ``[S, 28, 28]`` uint8 and labels ``[S]`` long of MNIST's train (or test) split under ``root``.

    Raises:
        ValueError: in one line naming the folder the four raw files must be in, when they are
            missing and ``download`` is off.
    """
    raw = Path(root) / "MNIST" / "raw"
    missing = [folder for folder in (raw, raw.parent, Path(root)) if not folder.exists()]  # deepest first
    try:
        dataset = MNIST(str(root), train=train, download=download)
    except RuntimeError as error:
        # torchvision says "Dataset not found" without download, and "Error downloading ..." when the download fails
        # (no network, say): either way the files are not where root says.
        if "Dataset not found" not in str(error) and "Error downloading" not in str(error):
            raise
        for folder in missing:  # torchvision makes the folders before it finds nothing in them
            with contextlib.suppress(OSError):
                folder.rmdir()
        how = ", or set download: true" if not download else f" (the download failed: {first_line(error)})"
        require(False, "root", f"a folder whose MNIST/raw holds the four raw MNIST files ({', '.join(RAW_FILES)}) "
                f"as {raw}/<name>{how}{relative_path_note(root)}", str(root))
    return dataset.data, dataset.targets.long()

