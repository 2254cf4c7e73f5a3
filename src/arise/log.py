"""Metric writers: CSV (the source for plots) and TensorBoard (live viewing).

Keys are namespaced as the ecosystem expects: `train/...`, `eval/...`, `rollout/...`, `time/...`.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

EPOCH_FIELDS = [
    "epoch", "step", "time/elapsed_s", "time/sps",
    "rollout/epoch_reward", "rollout/episode_reward", "rollout/average_reward", "rollout/episode_length",
    "rollout/reward_per_action", "rollout/episodes", "rollout/fell", "rollout/nonfinite", "rollout/noise_scale",
    "train/critic_loss", "train/actor_loss", "train/q_mean", "train/actor_lr", "train/critic_lr",
    "eval/mean_return", "eval/std_return", "eval/mean_length",
]
EPISODE_FIELDS = ["episode", "step", "return", "length", "terminated"]


class CsvLog:
    """Appends rows with a fixed header; empty cells where a value is absent this row."""

    def __init__(self, path: Path, fields: list[str]) -> None:
        self.fields = fields
        new = not path.exists() or path.stat().st_size == 0
        self.handle = path.open("a", newline="")
        self.writer = csv.DictWriter(self.handle, fieldnames=fields, extrasaction="ignore")
        if new:
            self.writer.writeheader()

    def write(self, row: dict[str, Any]) -> None:
        self.writer.writerow({k: _cell(v) for k, v in row.items()})
        self.handle.flush()

    def close(self) -> None:
        self.handle.close()


def _cell(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return value


class TensorBoardLog:
    def __init__(self, directory: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter  # imported only when wanted: it is slow

        self.writer = SummaryWriter(str(directory))

    def write(self, row: dict[str, Any], step: int) -> None:
        for key, value in row.items():
            if "/" in key and isinstance(value, int | float) and not math.isnan(value):
                self.writer.add_scalar(key, value, step)

    def histograms(self, tensors: dict[str, Any], step: int) -> None:
        for name, values in tensors.items():
            self.writer.add_histogram(name, values, step)

    def close(self) -> None:
        self.writer.close()


def truncate_csv(path: Path, column: str, last: float) -> None:
    """Drop rows whose `column` exceeds `last` (what a run logged after its last checkpoint), and a
    row cut short by a kill in the middle of writing it."""
    if not path.exists():
        return
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        return
    index = rows[0].index(column)
    kept = [rows[0]] + [r for r in rows[1:] if len(r) == len(rows[0]) and _number(r[index]) <= last]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as handle:
        csv.writer(handle).writerows(kept)
    tmp.replace(path)


def _number(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.inf


def read_csv(path: Path) -> dict[str, list[float]]:
    """Columns of a metrics CSV as float lists (NaN where a cell is empty)."""
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        return {}
    return {key: [float(r[key]) if r[key] not in ("", None) else math.nan for r in rows] for key in rows[0]}
