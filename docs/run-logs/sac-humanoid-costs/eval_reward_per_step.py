"""PyBullet humanoid runs' evaluations split into reward a step: alive, progress and the costs.

python docs/run-logs/sac-humanoid-costs/eval_reward_per_step.py RUN/metrics.csv [RUN/metrics.csv ...]
    [--every N] [--plot OUT.png]

The threshold (>= 2,500 in 1,000 steps) needs 2.5 a step; alive gives 2 while up, so progress (~ forward m/s)
must beat the electricity and joints-at-limit costs by 0.5 a step. --plot draws that margin for each run.
"""

import argparse
import math
from pathlib import Path

from arise.log import read_csv
from arise.status import reward_a_step

PARTS = ("alive", "progress", "electricity_cost", "joints_at_limit_cost")


def per_step(path: Path) -> list[tuple[int, float, float, dict[str, float]]]:
    """(step, return, length, {part: its reward a step}) of each evaluation."""
    metrics = read_csv(path)
    return [(int(metrics["step"][row]), value, metrics["eval/mean_length"][row], parts)
            for row, value in enumerate(metrics["eval/mean_return"])
            if not math.isnan(value) and (parts := reward_a_step(metrics, row))]


def margin(parts: dict[str, float]) -> float:
    return parts["progress"] + parts["electricity_cost"] + parts["joints_at_limit_cost"]


parser = argparse.ArgumentParser()
parser.add_argument("metrics", nargs="+", type=Path)
parser.add_argument("--every", type=int, default=1)
parser.add_argument("--plot", type=Path)
args = parser.parse_args()
runs = {path.parent.name: per_step(path) for path in args.metrics}
for name, evaluations in runs.items():
    print(f"{name}\nstep      return  length   alive progress electricity joints  progress-costs")
    for step, mean_return, length, parts in evaluations[::args.every]:
        print(f"{step:>8} {mean_return:>8.0f} {length:>7.0f} " + " ".join(f"{parts[p]:>8.2f}" for p in PARTS)
              + f" {margin(parts):>10.2f}")
if args.plot:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 4.5))
    for name, evaluations in runs.items():
        axes.plot([e[0] / 1e6 for e in evaluations], [margin(e[3]) for e in evaluations], label=name)
    axes.axhline(0.5, color="black", linestyle="--", linewidth=1, label="needed for 2,500 in 1,000 steps")
    axes.set_xlabel("env steps (millions)")
    axes.set_ylabel("progress - costs, a step (evaluation)")
    axes.set_title("PyBullet humanoid: forward progress against electricity and joint-limit costs")
    axes.legend()
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(args.plot, dpi=100)
    print(f"wrote {args.plot}")
