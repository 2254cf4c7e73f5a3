"""`arise status RUN`: where a run stands, read from its files only (safe while it trains)."""

from __future__ import annotations

import math
import time
from pathlib import Path

from arise.config import is_whole_number
from arise.errors import AriseError, CheckpointError
from arise.training import checkpoint
from arise.training.best import reached_in
from arise.training.logs import read_csv, read_run_config

RECENT_EPOCHS = 10  # steps/s is the mean over these last epochs


def last_value(values: list[float]) -> tuple[int, float] | None:
    """(row, value) of the last non-empty cell."""
    for row in range(len(values) - 1, -1, -1):
        if not math.isnan(values[row]):
            return row, values[row]
    return None


def age(path: Path) -> str:
    minutes = (time.time() - path.stat().st_mtime) / 60
    return f"{minutes:.0f} min ago" if minutes < 120 else f"{minutes / 60:.1f} h ago"


def evaluation_line(metrics: dict[str, list[float]], row: int) -> str:
    cells = {key: metrics[key][row] for key in ("eval/mean_return", "eval/std_return", "eval/mean_length",
                                                 "eval/falls", "eval/distance", "eval/torso_tilt_mean_deg",
                                                 "eval/torso_tilt_max_deg") if key in metrics}
    text = f"{cells['eval/mean_return']:.1f} ± {cells.get('eval/std_return', math.nan):.1f}"
    if not math.isnan(cells.get("eval/mean_length", math.nan)):
        text += f", length {cells['eval/mean_length']:.0f}"
    if not math.isnan(cells.get("eval/falls", math.nan)):  # runs logged before this column have none
        text += f", falls {cells['eval/falls']:.0f}"
    if not math.isnan(cells.get("eval/distance", math.nan)):
        text += f", distance {cells['eval/distance']:.2f} m"
    if not math.isnan(cells.get("eval/torso_tilt_mean_deg", math.nan)):
        text += (f", torso tilt {cells['eval/torso_tilt_mean_deg']:.0f}° "
                 f"(max {cells.get('eval/torso_tilt_max_deg', math.nan):.0f}°)")
    held_out, falls = metrics.get("eval/held_out_return"), metrics.get("eval/held_out_falls")
    if held_out and falls and not math.isnan(held_out[row]):  # played where it beat best.pt (best_check_episodes)
        text += f"; held out {held_out[row]:.1f}, falls {falls[row]:.0f}"
    return f"{text} at {metrics['step'][row]:,.0f} steps"


def reward_a_step(metrics: dict[str, list[float]], row: int) -> dict[str, float]:
    """An evaluation's reward components a step, by name (a body that reports them: the PyBullet humanoid's
    alive, progress and costs), which say what its return is made of; empty where the row has none."""
    length = metrics["eval/mean_length"][row] if "eval/mean_length" in metrics else math.nan
    if math.isnan(length) or length <= 0:
        return {}
    return {key.removeprefix("eval/reward_"): values[row] / length for key, values in metrics.items()
            if key.startswith("eval/reward_") and not math.isnan(values[row])}


def reward_parts_line(metrics: dict[str, list[float]], row: int) -> str | None:
    """reward_a_step as a status line: 2,500 in 1,000 steps needs 2.5 a step."""
    parts = reward_a_step(metrics, row)
    return "  its reward a step: " + ", ".join(f"{n} {v:+.2f}" for n, v in parts.items()) if parts else None


def run_status(run_dir: Path) -> str:
    """A few lines: progress and speed, last and best evaluation, checkpoint and memory files."""
    metrics_path = run_dir / "metrics.csv"
    config = read_run_config(run_dir)
    missing = [key for key in ("algorithm", "env") if key not in config]
    missing += [key for key in ("epochs", "steps") if not is_whole_number(config.get(key))]
    if missing:
        raise AriseError(f"'{run_dir / 'config.json'}' has no valid {', '.join(missing)}: the run's config is damaged")
    total = planned_steps(config)
    lines = [f"{config['algorithm']} on {config['env']} ({run_dir})"]
    latest = run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.LATEST
    # mmap: old checkpoints may hold gigabytes of memory inline
    saved = checkpoint.load(latest, mmap=True, needs=("step",)) if latest.is_file() else None
    target = config.get("target_return")
    ended = saved is not None and isinstance(target, int | float) and reached_in(saved.get("progress"), target)
    metrics = read_csv(metrics_path) if metrics_path.is_file() else {}
    if metrics:
        budget = config.get("max_hours") or 0.0
        lines += _progress_lines(metrics, metrics_path, total, _best_step(run_dir),
                                 float(budget) if isinstance(budget, int | float) else 0.0, ended)
    else:
        lines.append("  no epoch logged yet")
    lines.append(_checkpoint_line(run_dir, saved))
    if isinstance(target, int | float):
        lines.append(_target_line(saved, float(target)))
    return "\n".join(lines)


def planned_steps(config: dict) -> int:
    """epochs x steps of a run's config.json; 0 where either is missing or not a whole number."""
    epochs, steps = config.get("epochs"), config.get("steps")
    return epochs * steps if is_whole_number(epochs) and is_whole_number(steps) else 0


def _target_line(saved: dict | None, target: float) -> str:
    """Whether best.pt meets target_return, as latest.pt (`saved`) records it."""
    progress = saved.get("progress") if saved is not None else None
    if saved is not None and not isinstance(progress, dict):
        return f"  target_return {target:g}: not recorded in {checkpoint.LATEST} (it has no progress record)"
    score = progress.get("best_eval") if isinstance(progress, dict) else None
    if not isinstance(score, int | float) or not math.isfinite(score):
        return f"  target_return {target:g}: no best.pt scored yet"
    if reached_in(progress, target):
        return f"  target_return {target:g}: reached (best.pt {score:,.1f} with no falls): training ended there"
    falls = {True: "", False: ", some of its scored episodes fell"}.get(
        progress.get("best_fall_free"), ", its falls not recorded (a checkpoint from before target_return)")
    return f"  target_return {target:g}: not yet (best.pt {score:,.1f}{falls})"


def _best_step(run_dir: Path) -> int | None:
    """The step best.pt was saved at, where it exists and is readable (it only labels a line: a damaged one
    leaves the highest evaluation there)."""
    best = run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.BEST
    if not best.is_file():
        return None
    try:
        step = checkpoint.load(best, mmap=True, needs=("step",))["step"]
    except CheckpointError:
        return None
    return step if is_whole_number(step) else None


def _progress_lines(metrics: dict[str, list[float]], metrics_path: Path, total: int,
                    best_step: int | None, max_hours: float = 0.0, ended: bool = False) -> list[str]:
    """Progress and speed (against max_hours too, where the run has that budget; nothing to go where it `ended` at
    its target_return), then the last evaluation and best.pt's (the highest where best.pt is not logged)."""
    if not {"step", "time/elapsed_s", "time/sps"} <= metrics.keys():
        raise AriseError(f"'{metrics_path}' lacks the step and time/* columns: it is not an arise metrics file")
    step, elapsed = metrics["step"][-1], metrics["time/elapsed_s"][-1]
    recent = [v for v in metrics["time/sps"][-RECENT_EPOCHS:] if not math.isnan(v)]
    sps = sum(recent) / len(recent) if recent else math.nan
    left = (total - step) / sps / 3600 if sps > 0 and step < total and not ended else 0.0
    budget = ""
    if max_hours > 0:
        left, budget = min(left, max(0.0, max_hours - elapsed / 3600)), f" of its {max_hours:g} h budget"
    lines = [f"  progress: {step:,.0f} of {total:,} steps, {elapsed / 3600:.2f} h of training{budget}, "
             f"{sps:.0f} steps/s over the last {len(recent)} epochs" + (f", ~{left:.1f} h to go" if left else "")]
    evaluations = metrics.get("eval/mean_return", [])
    last = last_value(evaluations)
    if last is not None:
        rows = [r for r, v in enumerate(evaluations) if not math.isnan(v)]
        at_best_pt = [r for r in rows if metrics["step"][r] == best_step]
        best_row = at_best_pt[-1] if at_best_pt else max(rows, key=lambda r: evaluations[r])
        lines.append(f"  last evaluation: {evaluation_line(metrics, last[0])}")
        if parts := reward_parts_line(metrics, last[0]):
            lines.append(parts)
        lines.append(f"  best evaluation{' (best.pt)' if at_best_pt else ''}: {evaluation_line(metrics, best_row)}")
    return lines


def _checkpoint_line(run_dir: Path, saved: dict | None) -> str:
    """Where latest.pt (`saved`, None where there is none) stands and whether the replay memory is saved with it."""
    directory = run_dir / checkpoint.CHECKPOINT_DIR
    latest, memory = directory / checkpoint.LATEST, directory / checkpoint.MEMORY
    if saved is None:
        return f"  checkpoint: none yet (a resume needs {checkpoint.CHECKPOINT_DIR}/{checkpoint.LATEST})"
    step = saved["step"]
    if not is_whole_number(step):
        raise AriseError(f"checkpoint '{latest}' has no whole step count (got {step!r}): it is damaged; "
                         "use another checkpoint or retrain")
    text = f"  checkpoint: {checkpoint.LATEST} at {step:,} steps, written {age(latest)}"
    progress = saved.get("progress")
    if isinstance(progress, dict) and is_whole_number(threads := progress.get("threads")):
        text += f"; torch threads {threads} (a resume keeps them)"
    if isinstance(saved.get("rng"), dict) and "envs" in saved["rng"]:  # PPO's, TRPO's (training/rollouts.py)
        return text + "; a resume replays each env's episode in progress (no replay memory on-policy)"
    if "memory" in saved:
        return text + "; the replay memory inside it"
    if saved.get("memory_step") is None:
        return text + "; no replay memory saved (a resume refills it: see save_buffer)"
    if memory.is_file():
        return text + f"; replay memory beside it ({checkpoint.MEMORY}, {memory.stat().st_size / 1e9:.2f} GB)"
    return text + f"; its {checkpoint.MEMORY} is missing (a resume refills the memory)"
