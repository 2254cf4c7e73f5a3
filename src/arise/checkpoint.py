"""Checkpoints: written atomically (temp file, fsync, rename), read back with clear errors.

A checkpoint is a plain dict of tensors, numbers and lists, loaded with `weights_only=True`, so a
checkpoint from elsewhere cannot run code.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch

from arise.errors import CheckpointError

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
LATEST = "latest.pt"
BEST = "best.pt"
MEMORY = "memory.pt"  # the replay memory (save_buffer), beside latest.pt: large, never committed


def save(payload: dict[str, Any], path: Path) -> None:
    """Write so that a kill at any moment leaves either the old file or the new one, whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save({"format": FORMAT_VERSION, **payload}, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)  # make the rename itself durable
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def resolve(path: str | Path, which: str = LATEST) -> Path:
    """A checkpoint file, or a run directory whose checkpoints/<which> is meant."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_DIR / which
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' not found: give a .pt file or a run directory "
                              f"that has {CHECKPOINT_DIR}/{which}")
    return path


def load(path: str | Path, which: str = LATEST, mmap: bool = False) -> dict[str, Any]:
    """The checkpoint's dict; `mmap` maps tensors from the file instead of reading them all."""
    file = resolve(path, which)
    try:
        payload = torch.load(file, map_location="cpu", weights_only=True, mmap=mmap)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise CheckpointError(f"checkpoint '{file}' is corrupt or not an arise checkpoint ({first_line}); "
                              "use another checkpoint or retrain") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint '{file}' is not an arise checkpoint of format {FORMAT_VERSION}")
    return payload
