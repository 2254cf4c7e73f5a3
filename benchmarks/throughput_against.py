"""This commit's training throughput against another commit's, side by side on this machine.

Runs benchmarks/throughput.py of each commit (the other from a temporary git worktree, on this environment's
packages) case by case, alternating the two, for several rounds, and prints per case each commit's ratio against
Stable-Baselines3 (measured in the same run) as best and median over the rounds, and the change of the median. On
a busy or noisy machine single runs swing far more than the few percent a change may cost: read the best and
median of several rounds, not one run. Beside the ratio, the median of arise's own steps/s (the two commits' runs
alternate, so a drift of the machine's speed meets both) and of its loop's time over its bare update + env step
costs measured in the same process (throughput.py's loop/(update+env)): the loop's overhead, which the machine's
speed swings touch least.

    python benchmarks/throughput_against.py OLD_COMMIT [--rounds 3] [--steps 1000] [--cases ddpg-report sac-bf16]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CASES = ["ddpg-report", "ddpg-report-bf16", "ddpg-report-env-process", "ddpg-report-bf16-env-process", "td3-bf16",
         "td3-bf16-env-process", "sac-bf16", "sac-bf16-env-process"]
# throughput.py's summary row: case, env, arise sps, SB3 sps, ratio, update ms, env ms, loop ms, loop/(update+env)
ROW = re.compile(r"^(?P<case>[\w-]+)\s+\S+\s+(?P<arise>\d+)\s+(?P<sb3>\d+)\s+(?P<ratio>[\d.]+)x\s+[\d.]+\s+[\d.]+\s+"
                 r"[\d.]+\s+(?P<overhead>[\d.]+)x")
FIGURES = ("ratio", "arise", "overhead")  # arise/SB3, arise's steps/s, loop/(update+env)


def figures(tree: Path, case: str, steps: int) -> dict[str, float] | None:
    """The case's FIGURES from `tree`'s throughput.py, run on `tree`'s own source; None if it printed none."""
    env = {**os.environ, "PYTHONPATH": str(tree / "src")}
    run = subprocess.run([sys.executable, "benchmarks/throughput.py", "--steps", str(steps), "--cases", case],
                         cwd=tree, env=env, capture_output=True, text=True)
    for line in run.stdout.splitlines():
        if (match := ROW.match(line)) and match["case"] == case:
            return {name: float(match[name]) for name in FIGURES}
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", help="the commit to compare against, e.g. a release or the last landed one")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--cases", nargs="+", default=CASES)
    args = parser.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as folder:
        old = Path(folder) / "old"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(old), args.old], cwd=ROOT, check=True)
        try:
            runs: dict[tuple[str, str], list[dict[str, float]]] = {}
            for _ in range(args.rounds):
                for case in args.cases:
                    for name, tree in (("old", old), ("new", ROOT)):
                        if (value := figures(tree, case, args.steps)) is not None:
                            runs.setdefault((case, name), []).append(value)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, check=False)
    print(f"{args.old} (old) against {head.strip()} (new), {args.rounds} rounds of {args.steps} steps; ratio: "
          "arise/SB3, loop/(update+env): arise's loop time over its bare costs (lower is better)")
    print(f"{'case':36} {'ratio old best':>14} {'median':>7} {'new best':>9} {'median':>7} {'change':>7}   "
          f"{'arise sps old':>13} {'new':>5} {'change':>7}   {'loop/(update+env) old':>21} {'new':>5}")
    for case in args.cases:
        old_runs, new_runs = runs.get((case, "old"), []), runs.get((case, "new"), [])
        if not old_runs or not new_runs:
            print(f"{case:36} (no figure: a commit lacks the case, or it failed)")
            continue
        old, new = ({name: [run[name] for run in side] for name in FIGURES} for side in (old_runs, new_runs))
        median = {(side, name): statistics.median(values[name]) for side, values in (("old", old), ("new", new))
                  for name in FIGURES}
        print(f"{case:36} {max(old['ratio']):13.2f}x {median['old', 'ratio']:6.2f}x {max(new['ratio']):8.2f}x "
              f"{median['new', 'ratio']:6.2f}x {median['new', 'ratio'] / median['old', 'ratio'] - 1:+7.1%}   "
              f"{median['old', 'arise']:13.0f} {median['new', 'arise']:5.0f} "
              f"{median['new', 'arise'] / median['old', 'arise'] - 1:+7.1%}   "
              f"{median['old', 'overhead']:20.2f}x {median['new', 'overhead']:4.2f}x")


if __name__ == "__main__":
    main()
