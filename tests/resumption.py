"""What the resume tests share: a run trained at once beside the same run stopped and resumed, and a run killed
with SIGKILL after its first checkpoint."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from arise.config import validate
from arise.training import checkpoint
from arise.training.frame import TrainResult
from arise.training.logs import read_csv
from arise.training.run import resume, train


def whole_and_split(values: dict[str, Any], root: Path, epochs: int,
                    split_at: int) -> tuple[TrainResult, TrainResult, dict[str, list], dict[str, list]]:
    """Trains `values` for `epochs` epochs in root/whole, and for `split_at` epochs (a checkpoint at the end) in
    root/split, then resumes that to `epochs`: the whole run's result, the resume's, and both metrics.csv."""
    whole = train(validate({**values, "epochs": epochs}), root, "whole")
    train(validate({**values, "epochs": split_at, "checkpoint_interval": split_at}), root, "split")
    resumed = resume(root / "split", [f"epochs={epochs}"])
    return whole, resumed, read_csv(root / "whole" / "metrics.csv"), read_csv(root / "split" / "metrics.csv")


def kill_after_first_checkpoint(train_args: list[str], run_dir: Path, epochs: int) -> int:
    """Runs `python -m arise.cli train *train_args` (which must write run_dir), kills it with SIGKILL about a second
    after its first checkpoint, and returns the epoch its checkpoint holds (asserted between 2 and `epochs`)."""
    process = subprocess.Popen([sys.executable, "-m", "arise.cli", "train", *train_args],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest = run_dir / "checkpoints" / "latest.pt"
    deadline = time.monotonic() + 120
    while not latest.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # kill somewhere in the middle of later epochs
    process.send_signal(signal.SIGKILL)
    process.wait()
    saved_epoch = checkpoint.load(run_dir)["epoch"]
    assert 2 <= saved_epoch < epochs
    return saved_epoch
