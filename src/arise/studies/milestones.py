"""When a walking run first stood, walked and reached its body's threshold, and how its best.pt plays episodes it
never saw: `arise milestones`, one row a run.

Read from metrics.csv's evaluations (deterministic episodes, the same seeds at every evaluation): a run stood at its
first evaluation in which no episode fell, walked at its first without a fall that went WALK_DISTANCE_M on average,
and reached the threshold at its first without a fall whose mean return is at least the threshold. Hours are its
training wall-clock there (time/elapsed_s). A run passes when best.pt, over held-out episodes, scores the threshold
with at most `max_falls` falls."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arise.envs.registry import REGISTRY
from arise.errors import AriseError
from arise.training.evaluation import EVAL_SEED_OFFSET, Evaluation
from arise.training.logs import read_csv, read_run_config

WALK_DISTANCE_M = 10.0  # 1,000 steps (15-16.5 s) at ~0.65 m/s: a gait, not a lean or a shuffle
# Returns over 1,000 steps without a fall that take a walk, not a stand: the alive bonus alone gives Humanoid-v5
# ~5,000 and the PyBullet humanoid ~2,000 (Roboschool's own threshold for its humanoid was 3,500)
WALKING_THRESHOLDS = {"humanoid": 2500.0, "humanoid-mujoco": 6000.0}


def walking_threshold(env: str) -> float | None:
    """The threshold of a body known by its short name or its Gymnasium id (None: no threshold for it)."""
    for name, threshold in WALKING_THRESHOLDS.items():
        if env in (name, REGISTRY[name].env_id):
            return threshold
    return None


def thousands(step: int) -> str:
    return f"{step / 1000:,.0f}k" if step >= 10_000 else f"{step:,}"


@dataclass(frozen=True)
class EvaluationPoint:
    """One evaluation of a run, as metrics.csv logged it."""

    step: int
    hours: float
    mean_return: float
    falls: float
    distance: float  # NaN: the body logs none

    def cell(self) -> str:
        distance = "" if math.isnan(self.distance) else f", {self.distance:.1f} m"
        return f"{thousands(self.step)}, {self.hours:.2f} h ({self.mean_return:,.0f}{distance})"


@dataclass(frozen=True)
class RunMilestones:
    run_dir: Path
    config: dict[str, Any]
    threshold: float
    stood: EvaluationPoint | None
    walked: EvaluationPoint | None
    reached: EvaluationPoint | None
    best: EvaluationPoint  # the evaluation with the highest mean return
    last_step: int
    last_hours: float


class NotEvaluatedError(AriseError):
    """A run with no evaluation logged yet (a sweep's run that has just started)."""


def evaluation_points(run_dir: Path) -> tuple[list[EvaluationPoint], dict[str, list[float]]]:
    """The run's evaluations in order, and its metrics.csv columns."""
    columns = read_csv(run_dir / "metrics.csv")
    if not columns:
        raise NotEvaluatedError(f"'{run_dir / 'metrics.csv'}' has no epoch yet: give runs that have evaluated")
    if missing := [key for key in ("time/elapsed_s", "eval/mean_return", "eval/falls") if key not in columns]:
        raise AriseError(f"'{run_dir / 'metrics.csv'}' has no {', '.join(missing)} column: it is not a metrics file "
                         "arise wrote, or its header is damaged")
    distances = columns.get("eval/distance", [math.nan] * len(columns["step"]))
    points = [EvaluationPoint(int(step), seconds / 3600, value, falls, distance)
              for step, seconds, value, falls, distance in zip(columns["step"], columns["time/elapsed_s"],
                                                                columns["eval/mean_return"], columns["eval/falls"],
                                                                distances, strict=True) if not math.isnan(value)]
    if not points:
        raise NotEvaluatedError(f"'{run_dir}' has not evaluated yet: give runs that have (eval_interval > 0)")
    return points, columns


def run_milestones(run_dir: Path, threshold: float | None = None) -> RunMilestones:
    """A run's milestones against `threshold` (default: its body's walking threshold)."""
    config = read_run_config(run_dir)
    env = str(config.get("env"))
    if threshold is None and (threshold := walking_threshold(env)) is None:
        raise AriseError(f"'{run_dir}' trains {env}, which has no walking threshold: give one with --threshold")
    points, columns = evaluation_points(run_dir)

    def first(condition: Callable[[EvaluationPoint], bool]) -> EvaluationPoint | None:
        return next((e for e in points if e.falls == 0 and condition(e)), None)

    return RunMilestones(run_dir, config, threshold, first(lambda e: True),
                         first(lambda e: e.distance >= WALK_DISTANCE_M), first(lambda e: e.mean_return >= threshold),
                         max(points, key=lambda e: e.mean_return), int(columns["step"][-1]),
                         columns["time/elapsed_s"][-1] / 3600)


def check_held_out(run: RunMilestones, first_seed: int, episodes: int) -> None:
    """Held-out episodes must not replay a reset seed the run evaluated on (its evaluations' and best.pt's
    checks'), as `arise evaluate --seed` numbers them."""
    seed = int(run.config.get("seed", 0))
    used = range(seed, seed + int(run.config.get("eval_episodes", 0)) + int(run.config.get("best_check_episodes", 0)))
    if overlap := set(range(first_seed, first_seed + episodes)) & set(used):
        raise AriseError(f"--seed {first_seed} replays episodes '{run.run_dir}' evaluated on (reset seeds "
                         f"{EVAL_SEED_OFFSET + min(overlap)}-{EVAL_SEED_OFFSET + max(overlap)}): give a --seed past "
                         f"{used.stop - 1}")


def passes(held_out: Evaluation, threshold: float, max_falls: int) -> bool:
    return held_out.mean >= threshold and held_out.falls <= max_falls


def held_out_cell(held_out: Evaluation) -> str:
    parts = [f"{held_out.mean:,.0f} ± {held_out.std:,.0f}", f"{held_out.falls} falls"]
    for metric, unit in (("distance", " m"), ("speed", " m/s"), ("torso_tilt_mean_deg", "° tilt")):
        if (value := held_out.mean_metric(metric)) is not None:
            parts.append(f"{value:.1f}{unit}")
    return ", ".join(parts)


def table(runs: list[RunMilestones], held_out: list[Evaluation] | None = None, max_falls: int = 1) -> str:
    """Markdown, a row a run, and a closing line: how many passed (with held-out episodes) and the median
    hours to the threshold over all runs (a run that never reached it counts as never)."""
    thresholds = {run.threshold for run in runs}
    reach = f"≥ {thresholds.pop():,.0f}" if len(thresholds) == 1 else "≥ its threshold"
    header = f"| run | seed | stood | walked (≥ {WALK_DISTANCE_M:g} m) | {reach}, no falls | best evaluation |"
    rule = "|---|---|---|---|---|---|"
    if held_out is not None:
        header += f" best.pt over {len(held_out[0].episodes)} held-out episodes | passes |"
        rule += "---|---|"
    lines = [header, rule]
    for i, run in enumerate(runs):
        cells = [run.run_dir.name, str(run.config.get("seed", 0))]
        for point in (run.stood, run.walked, run.reached):
            cells.append(point.cell() if point else f"not by {thousands(run.last_step)} ({run.last_hours:.2f} h)")
        cells.append(run.best.cell())
        if held_out is not None:
            cells += [held_out_cell(held_out[i]), "yes" if passes(held_out[i], run.threshold, max_falls) else "no"]
        lines.append("| " + " | ".join(cells) + " |")
    median = float(np.median([run.reached.hours if run.reached else math.inf for run in runs]))
    summary = (f"median hours to the threshold: {median:.2f} h" if math.isfinite(median)
               else "median hours to the threshold: not reached by half the runs or more")
    if held_out is not None:
        passed = sum(passes(h, run.threshold, max_falls) for h, run in zip(held_out, runs, strict=True))
        summary = f"{passed} of {len(runs)} pass (at most {max_falls} falls); " + summary
    return "\n".join([*lines, "", summary])
