"""Studies: a base config, a grid of overrides and seeds, run as one sweep directory.

STUDY.json:
    {"name": "batch-size", "base": "ddpg/pendulum", "set": {"epochs": 50},
     "grid": {"batch_size": [64, 128, 256]}, "seeds": [0, 1, 2]}
Every run gets its own run directory (`<sweep>/<key=value,...>,seed=<s>/`) with its resolved config;
`summary.csv` lists them all. Running the sweep again skips finished runs and resumes unfinished ones
from their last checkpoint. Runs go to local processes (by default as many as the cores hold, a core for each of
a run's threads: one unless the study's set gives more), or to a Ray cluster
(`sweep_ray.py`, whose run_on_ray the CLI hands run_sweep as its executor).
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from arise.config import (
    RunConfig,
    base_with_set,
    check_plain_name,
    differing_keys,
    is_whole_number,
    read_json,
    validate,
    without_retired,
)
from arise.envs.mirror import mirror_for
from arise.envs.registry import resolve
from arise.errors import AriseError, CheckpointError, ConfigError, DivergedError, EnvError, RunBusyError
from arise.training import checkpoint, runlock
from arise.training.best import reached_in
from arise.training.logs import read_csv, read_run_config
from arise.training.status import age, last_value, planned_steps

if TYPE_CHECKING:
    from arise.training.frame import EvaluationCallback

STUDY_KEYS = {"name", "base", "set", "grid", "seeds", "workers", "description"}


@dataclass(frozen=True)
class Run:
    name: str
    group: str  # the run's overrides without the seed: runs of one group differ only in seed
    config: RunConfig


@dataclass(frozen=True)
class Study:
    name: str
    runs: list[Run]
    workers: int | None = None  # the most runs at once (a study meant to train beside another); None: the cores'


DIVERGED = "DIVERGED"  # in a run directory: the agent diverged; the sweep counts the run as finished


def _label(values: dict[str, Any]) -> str:
    def text(value: Any) -> str:
        return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))

    return ",".join(f"{k}={text(v)}" for k, v in values.items()) or "base"


def load_study(path: str | Path) -> Study:
    """Read and expand a study; every run's config is validated before anything runs."""
    spec = read_json(path, kind="study", keys=STUDY_KEYS)
    if "name" not in spec or "base" not in spec:
        raise ConfigError(f"{path}: a study needs 'name' and 'base' (a preset or config file)")
    check_plain_name(spec["name"], str(path))
    workers = spec.get("workers")
    if workers is not None and not (is_whole_number(workers) and workers >= 1):
        raise ConfigError(f"{path}: workers must be a whole number >= 1, the most runs to train at once "
                          f"(got {workers!r})")
    seeds = spec.get("seeds", [0])
    if is_whole_number(seeds) and seeds >= 1:
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(is_whole_number(v) and v >= 0 for v in seeds):
        raise ConfigError(f"{path}: seeds must be a count >= 1 or a non-empty list of seeds >= 0 "
                          f"(got {spec.get('seeds')!r})")
    if len(set(seeds)) != len(seeds):  # the same run twice would count as two seeds in every band
        raise ConfigError(f"{path}: seeds {seeds} repeat a seed; give each once")
    grid: dict[str, list[Any]] = spec.get("grid", {})
    if not isinstance(grid, dict) or not isinstance(spec.get("set", {}), dict):
        raise ConfigError(f"{path}: 'grid' and 'set' must be JSON objects of config keys, e.g. "
                          '"grid": {"tau": [0.01, 0.1]}')
    if "seed" in grid or "seed" in spec.get("set", {}):  # 'seeds' would silently override it
        raise ConfigError(f"{path}: give seeds in 'seeds', not as a 'seed' in 'grid' or 'set'")
    if any(not isinstance(v, list) or not v for v in grid.values()):
        raise ConfigError(f"{path}: every grid entry must be a non-empty list of values")
    # one torch thread a run, so that the workers share the cores, unless the study gives its runs more
    base = {**base_with_set(spec, path), "threads": spec.get("set", {}).get("threads", 1)}
    runs = []
    for combination in itertools.product(*grid.values()):
        overrides = dict(zip(grid, combination, strict=True))
        group = _label(overrides)
        for seed in seeds:
            name = f"{group},seed={seed}"
            runs.append(Run(name, group, validate({**base, **overrides, "seed": seed}, source=f"{path} run {name}")))
    for env in {run.config.env for run in runs}:  # a misspelt env would fail every run of it, one after another
        try:
            resolve(env)
        except EnvError as error:
            raise ConfigError(f"{path}: {error}") from None
    for run in runs:  # the body checks a trainer makes before its env is built, as cheap here
        if run.config.mirror_augmentation or run.config.trains_symmetry_loss:
            mirror_for(resolve(run.config.env), f"mirror_augmentation false and symmetry_loss 0 (run {run.name})")
    twice = [run.name for i, run in enumerate(runs) if any(run.config == other.config for other in runs[:i])]
    if twice:  # one directory for two runs, and every summary and band counting it twice
        raise ConfigError(f"{path}: the grid gives the same run more than once ({', '.join(twice[:3])}); "
                          "give each value once")
    return Study(spec["name"], runs, workers)


def status(run_dir: Path, config: RunConfig) -> str:
    """'done', 'diverged' (stopped for good: a resume would diverge again, bit for bit, or run on unchecked
    past a critic_loss_limit stop), 'partial' (has
    a checkpoint to resume from) or 'new' (none: whatever the directory holds is set aside). An
    unreadable checkpoint stops the sweep: that run's data is left where it is."""
    has_checkpoint = (run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.LATEST).is_file()
    diverged = (run_dir / DIVERGED).is_file()
    if diverged or has_checkpoint:  # a result: of this study's configuration?
        _refuse_other_config(run_dir, config)
    if diverged:
        return "diverged"
    if not has_checkpoint:
        return "new"
    try:
        saved = checkpoint.load(run_dir, needs=checkpoint.TRAINING_KEYS)
    except CheckpointError as error:
        raise CheckpointError(f"{error} (sweep run '{run_dir}' was left as it is: move it away to train "
                              "it again)") from None
    out_of_time = config.max_hours > 0 and float(saved["progress"].get("elapsed_s", 0)) >= config.max_hours * 3600
    finished = saved["epoch"] >= config.epochs or out_of_time or reached_in(saved["progress"], config.target_return)
    return "done" if finished else "partial"


def cores_a_run(runs: Iterable[Run]) -> int:
    """The cores the busiest of these runs takes: its threads, a run that leaves them to torch (0) counted as 1."""
    return max(max(1, run.config.threads) for run in runs)


def runs_in(directory: Path) -> list[Path]:
    """The run directories (those with a config.json) directly inside a directory, by name: a sweep's runs."""
    return sorted(path for path in directory.iterdir() if (path / "config.json").is_file()) if directory.is_dir() \
        else []


def runs_named_by(path: Path) -> list[Path]:
    """The run directories a path stands for: itself where it is a run (it has a config.json), else the sweep
    runs inside it, else itself (so that the caller's one-line error names the path it was given)."""
    return [path] if (path / "config.json").exists() else runs_in(path) or [path]


def sweep_status(sweep_dir: Path) -> str:
    """A line a run of the sweep directory (those that have a config.json, by name): its progress, its last
    evaluation and how long ago it last logged, or that it diverged."""
    runs = runs_in(sweep_dir)
    lines = [f"sweep {sweep_dir}: {len(runs)} runs"]
    for run in runs:
        config = read_run_config(run)
        total = planned_steps(config)
        metrics_path = run / "metrics.csv"
        metrics = read_csv(metrics_path) if metrics_path.is_file() else {}
        if not metrics:
            lines.append(f"  {run.name}: no epoch logged yet")
            continue
        text = (f"  {run.name}: {metrics['step'][-1]:,.0f} of {total:,} steps, "
                f"{metrics.get('time/elapsed_s', [math.nan])[-1] / 3600:.2f} h")
        if (last := last_value(metrics.get("eval/mean_return", []))) is not None:
            text += f"; last evaluation {last[1]:.1f} at {metrics['step'][last[0]]:,.0f}"
        text += f"; logged {age(metrics_path)}"
        lines.append(text + ("; DIVERGED" if (run / DIVERGED).is_file() else ""))
    return "\n".join(lines)


def _trained_config(run_dir: Path) -> RunConfig | None:
    """The run directory's config.json, validated; None where it is unreadable (the checkpoint's and the resume's
    own checks then name what is wrong with the directory)."""
    try:
        return validate(without_retired(read_json(run_dir / "config.json")), source=f"{run_dir}/config.json")
    except ConfigError:
        return None


def _refuse_other_config(run_dir: Path, config: RunConfig) -> None:
    """A ConfigError where the run directory was trained with other learning settings than the study
    gives it now (the study was edited): its results would be filed under settings they never had."""
    from arise.training.resume import RESUMABLE_BOOKKEEPING

    trained = _trained_config(run_dir)
    if trained is None:
        return
    differ = sorted(differing_keys(trained, config, RESUMABLE_BOOKKEEPING))
    if differ:
        shown = ", ".join(f"{key}={getattr(trained, key)!r}" for key in differ[:3])
        raise ConfigError(f"sweep run '{run_dir}' was trained with {shown}, not what the study gives it now: "
                          "the study changed; move that directory away, or give the study another name")


def set_aside(run_dir: Path) -> Path:
    """Rename a run directory to the first free `<name>.unfinished[-N]` beside it (the sweep's summary
    and plots list runs by name, so they never pick it up)."""
    aside, number = run_dir.with_name(f"{run_dir.name}.unfinished"), 1
    while aside.exists():
        number += 1
        aside = run_dir.with_name(f"{run_dir.name}.unfinished-{number}")
    run_dir.rename(aside)
    return aside


def execute(run: Run, sweep_dir: str, on_evaluation: EvaluationCallback | None = None) -> str:
    """One run in a worker process (on its config's threads: one, unless the study set more)."""
    from arise.training.run import resume, train

    run_dir = Path(sweep_dir) / run.name
    try:
        state = "new"
        if run_dir.exists():
            with runlock.training(run_dir):  # judged, and set aside, while no other sweep trains it
                state = status(run_dir, run.config)
                if state == "new" and runlock.holds_anything(run_dir):  # never checkpointed: kept, not deleted
                    aside = set_aside(run_dir)
                    print(f"sweep run '{run_dir}' has no checkpoint to resume from: moved to '{aside}', "
                          "training it afresh")
        if state == "done":
            return "skipped"
        if state == "diverged":
            return "diverged"
        if state == "partial":  # the study may have grown, or moved the run's end (status judged it so)
            resume(run_dir, resume_overrides(run_dir, run.config), on_evaluation)
            return "resumed"
        train(run.config.model_copy(update={"plot": "none"}), Path(sweep_dir), run.name, on_evaluation)
    except DivergedError as error:  # a result of this configuration, not a fault: the sweep goes on
        (run_dir / DIVERGED).write_text(f"{error}\n")
        return "diverged"
    except RunBusyError:  # another sweep of the same directory trains it now: its outcome is that one's
        return "busy"
    return "trained"


def resume_overrides(run_dir: Path, config: RunConfig) -> list[str]:
    """The --set values that resume a partial run as the study now gives it: its ends (epochs, max_hours,
    target_return), and every other bookkeeping key the study has changed since the run was trained (such as
    best_check_episodes), but plot, which a sweep's runs leave to `arise plot`."""
    from arise.training.resume import RESUMABLE_BOOKKEEPING

    ends = ["epochs", "max_hours", "target_return"]
    trained = _trained_config(run_dir) or config
    values = config.model_dump(mode="json")
    keys = ends + sorted(key for key in RESUMABLE_BOOKKEEPING - {*ends, "plot"}
                         if getattr(trained, key) != getattr(config, key))
    return [f"{key}={json.dumps(values[key])}" for key in keys]


def _outcome(run: Run, sweep_dir: str) -> tuple[str, str]:
    """(execute's outcome, ""), or ("failed", the one-line error) where the run refused to train (its settings on
    its body, a damaged file of its own): that is the run's fault, and the other runs go on."""
    try:
        return execute(run, sweep_dir), ""
    except AriseError as error:
        return "failed", str(error)


# Runs a study's unfinished runs elsewhere (sweep_ray.run_on_ray with its address): (study, sweep dir, workers)
# -> each run's outcome, in the study's order
Executor = Callable[[Study, Path, int | None], list[str]]


def run_sweep(study: Study, sweep_dir: Path, workers: int | None = None, executor: Executor | None = None
              ) -> dict[str, str]:
    """Run every unfinished run of the study, in local processes or with `executor`; returns each run's outcome
    (trained, resumed, skipped, diverged, busy). Runs that fail with a one-line error do not stop the others: once
    they all end and the summary is written, one AriseError names each failed run and its error."""
    sweep_dir.mkdir(parents=True, exist_ok=True)
    for run in study.runs:  # an edited study or a damaged checkpoint stops it before any worker trains
        if (sweep_dir / run.name).is_dir():
            status(sweep_dir / run.name, run.config)
    errors: dict[str, str] = {}  # Ray's trials fail with their own summary (run_on_ray)
    if executor is not None:
        outcomes = executor(study, sweep_dir.resolve(), workers or study.workers)
    else:
        threads = cores_a_run(study.runs)  # each worker's, so that the workers share the cores
        workers = workers or study.workers or max(1, min(len(study.runs), (os.cpu_count() or 1) // threads))
        if workers == 1:
            ended = [_outcome(run, str(sweep_dir)) for run in study.runs]
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                ended = list(pool.map(_outcome, study.runs, [str(sweep_dir)] * len(study.runs)))
        outcomes = [outcome for outcome, _ in ended]
        errors = {run.name: error for run, (_, error) in zip(study.runs, ended, strict=True) if error}
    write_summary(study, sweep_dir)
    if errors:
        raise AriseError(f"{len(errors)} of {len(study.runs)} runs failed (the others ended, summary written): "
                         + "; ".join(f"{name}: {error}" for name, error in errors.items())
                         + "; fix what each names and run the sweep again to train them")
    return {run.name: outcome for run, outcome in zip(study.runs, outcomes, strict=True)}


def write_summary(study: Study, sweep_dir: Path) -> Path:
    from arise.training.logs import replace_rows

    rows = [["run", "group", "seed", "steps", "final_eval", "best_eval"]]
    for run in study.runs:  # every file read before summary.csv is replaced: a damaged one leaves it as it was
        metrics = sweep_dir / run.name / "metrics.csv"
        columns = read_csv(metrics) if metrics.is_file() else {}  # a run that diverged before logging
        evals = [v for v in columns.get("eval/mean_return", []) if v == v]
        rows.append([run.name, run.group, run.config.seed, int(columns["step"][-1]) if evals else 0,
                     f"{evals[-1]:.6g}" if evals else "", f"{max(evals):.6g}" if evals else ""])
    path = sweep_dir / "summary.csv"
    replace_rows(path, rows)
    (sweep_dir / "sweep.json").write_text(json.dumps({"name": study.name, "runs": [r.name for r in study.runs]},
                                                     indent=2) + "\n")
    return path
