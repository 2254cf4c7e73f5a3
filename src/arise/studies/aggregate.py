"""Across seeds: mean curves with 95% bootstrap confidence bands and the interquartile mean (IQM)
at the final budget, as rliable computes them (Agarwal et al. 2021), for `arise plot`.

Written here rather than taken from rliable: its intervals are a stratified bootstrap across tasks, which for one
task (a study's body) is the percentile bootstrap over runs below, and its IQM is scipy's trimmed mean of 25%
(iqm below, fractional at the quartiles as rliable's is); rliable brings arch, scipy and absl (its pinned
release, 1.2.0) into every install for these two functions of a few lines, which tests/test_sweep.py checks
against hand-computed cases."""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arise.errors import AriseError
from arise.training.logs import read_csv, read_run_config

BOOTSTRAP_SAMPLES = 2000


def iqm(values: np.ndarray) -> float:
    """Mean of the middle 50% (scores sorted, the lowest and highest quarters dropped, fractionally)."""
    x = np.sort(np.asarray(values, dtype=np.float64))
    n = len(x)
    lo, hi = 0.25 * n, 0.75 * n
    weights = np.clip(np.minimum(np.arange(1, n + 1), hi) - np.maximum(np.arange(n), lo), 0, None)
    return float((weights * x).sum() / weights.sum())


def bootstrap_ci(values: np.ndarray, statistic=np.mean, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over runs."""
    values = np.asarray(values, dtype=np.float64)
    rng = np.random.default_rng(seed)
    draws = rng.choice(values, size=(BOOTSTRAP_SAMPLES, len(values)), replace=True)
    stats = np.apply_along_axis(statistic, 1, draws)
    tail = (1 - level) / 2
    return float(np.quantile(stats, tail)), float(np.quantile(stats, 1 - tail))


LOSS_COLUMNS = ("train/critic_loss", "train/value_loss")  # off-policy critics, on-policy value nets


@dataclass
class Group:
    label: str
    steps: np.ndarray            # evaluation steps shared by all runs of the group
    returns: np.ndarray          # [runs, evaluations]
    hours: np.ndarray            # [runs, evaluations]: training wall-clock (time/elapsed_s) at each
    falls: np.ndarray            # [runs, evaluations]: evaluation episodes that fell (NaN: not logged)
    critic_loss: np.ndarray      # [runs, epochs]: the critic's loss, or the value net's
    loss_steps: np.ndarray


def load_groups(paths: list[Path], seeds_of: str | None = None, hours: float | None = None) -> dict[str, Group]:
    """Run directories grouped by their sweep group (or alone); a sweep directory expands to its runs.
    With several sweeps their groups are told apart by the sweep directory's name. `seeds_of` pools
    run directories trained apart (long runs) as the seeds of one configuration with that label. `hours`: each
    run's evaluations within that much training wall-clock only (an equal-time budget)."""
    if twice := [str(p) for i, p in enumerate(paths) if any(p.resolve() == q.resolve() for q in paths[:i])]:
        raise AriseError(f"'{twice[0]}' is named twice: its runs would count twice; name each directory once")
    if seeds_of is not None:
        check_same_configuration(paths)
        runs = [(seeds_of, path) for path in paths]
        return groups_of(runs, hours)
    runs: list[tuple[str, Path]] = []
    sources: dict[str, set[tuple[Path, str]]] = {}  # label -> the sweep groups or run directories behind it
    several = sum((path / "sweep.json").is_file() for path in paths) > 1
    for path in paths:
        name_of = Path(os.path.abspath(path)).name  # `arise plot .` names the directory, not ''; links keep theirs
        if (path / "sweep.json").is_file():
            for name in sweep_runs(path):
                group = name.rsplit(",seed=", 1)[0]
                label = (name_of if group == "base" else f"{name_of}: {group}") if several else group
                runs.append((label, path / name))
                sources.setdefault(label, set()).add((path.resolve(), group))
        elif (path / "metrics.csv").is_file():
            runs.append((name_of, path))
            sources.setdefault(name_of, set()).add((path.resolve(), ""))
        else:
            raise AriseError(f"'{path}' is neither a sweep directory (sweep.json, written when a sweep "
                             "finishes) nor a run directory (metrics.csv)")
    for label, behind in sources.items():
        if len(behind) > 1:  # pooled as seeds of one configuration unchecked: --seeds-of checks that
            where = ", ".join(sorted(str(path) for path, _ in behind))
            raise AriseError(f"'{label}' names runs of different directories ({where}): rename one of them, or "
                             "pool run directories trained apart as seeds with --seeds-of LABEL")
    return groups_of(runs, hours)


def sweep_runs(sweep_dir: Path) -> list[str]:
    """The run names a sweep directory's sweep.json lists."""
    try:
        runs = json.loads((sweep_dir / "sweep.json").read_text()).get("runs")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        runs = None
    if not isinstance(runs, list) or not all(isinstance(name, str) for name in runs):
        raise AriseError(f"'{sweep_dir / 'sweep.json'}' is damaged (no list of runs): run the sweep again to "
                         "rewrite it (finished runs are skipped)")
    return runs


def check_same_configuration(paths: list[Path]) -> None:
    """Runs pooled as seeds must differ only in their seed and in what a resume may change without changing
    what is learnt (epochs, intervals, threads, precision...): else their band would mix configurations."""
    from arise.config import RunConfig, is_whole_number
    from arise.training.resume import RESUMABLE_BOOKKEEPING

    defaults = {name: field.default for name, field in RunConfig.model_fields.items()}
    configs = {}
    for path in paths:
        if not (path / "config.json").is_file() or not (path / "metrics.csv").is_file():
            raise AriseError(f"'{path}' is not a run directory (config.json and metrics.csv): --seeds-of pools "
                             "run directories")
        configs[path] = {**defaults, **read_run_config(path)}  # a key added since the run started: its default
    seeds = [configs[path].get("seed") for path in paths]
    for path, seed in zip(paths, seeds, strict=True):
        if not is_whole_number(seed):
            raise AriseError(f"'{path / 'config.json'}' gives seed {seed!r}, not a whole number: the file was edited "
                             "or is damaged; restore its seed")
    if len(set(seeds)) < len(seeds):
        raise AriseError(f"runs with the same seed cannot be pooled as seeds (seeds {seeds}); drop the repeats")
    first, *others = paths
    ignored = RESUMABLE_BOOKKEEPING | {"seed"}
    for other in others:
        keys = sorted(k for k in configs[first].keys() | configs[other].keys()
                      if k not in ignored and configs[first].get(k) != configs[other].get(k))
        if keys:
            raise AriseError(f"'{first}' and '{other}' differ in {', '.join(keys)}: only runs that differ in their "
                             "seed can be pooled as seeds; plot them without --seeds-of")


def groups_of(runs: list[tuple[str, Path]], hours: float | None = None) -> dict[str, Group]:
    """The runs' evaluations per label, each group cut to the steps at which all its runs evaluated (within
    `hours` of training each, where given)."""
    by_label: dict[str, list[tuple[Path, dict[str, list[float]]]]] = {}
    for label, run in runs:
        by_label.setdefault(label, []).append((run, read_csv(run / "metrics.csv")))
    groups = {}
    for label, tables in by_label.items():
        evaluations, losses = [], []
        for run, columns in tables:
            if not {"step", "eval/mean_return"} <= columns.keys() or all(v != v for v in columns["eval/mean_return"]):
                raise AriseError(f"'{run}' has no evaluation yet (metrics.csv): plot runs that have evaluated")
            loss = next((columns[key] for key in LOSS_COLUMNS if key in columns), None)
            if loss is None:
                raise AriseError(f"'{run / 'metrics.csv'}' has no {' or '.join(LOSS_COLUMNS)} column: it is not a "
                                 "file arise wrote, or its header is damaged")
            losses.append(loss)
            seconds = columns.get("time/elapsed_s", [float("nan")] * len(columns["step"]))
            falls = columns.get("eval/falls", [float("nan")] * len(columns["step"]))
            evaluations.append({step: (value, elapsed / 3600, fell) for step, value, elapsed, fell in
                                zip(columns["step"], columns["eval/mean_return"], seconds, falls, strict=True)
                                if value == value and (hours is None or elapsed / 3600 <= hours)})
        if hours is not None and not all(evaluations):
            raise AriseError(f"a run of '{label}' did not evaluate within {hours:g} hours of training: give "
                             "--hours more")
        shared = sorted(set.intersection(*(set(e) for e in evaluations)))  # runs may evaluate at other steps
        if not shared:
            steps = "; ".join(f"{run}: {min(e):.0f}-{max(e):.0f}" for (run, _), e in
                              zip(tables, evaluations, strict=True))
            raise AriseError(f"the runs of '{label}' never evaluated at the same step ({steps}), so they have no "
                             "curve in common: plot them apart")
        points = np.array([[e[s] for s in shared] for e in evaluations])  # [runs, evaluations, 3]
        loss_length = min(sum(step <= shared[-1] for step in t["step"]) for _, t in tables)  # as far as the band
        groups[label] = Group(label, np.array(shared), points[..., 0], points[..., 1], points[..., 2],
                              np.array([loss[:loss_length] for loss in losses]),
                              np.array(tables[0][1]["step"][:loss_length]))
    return groups


def drop_after_best(returns: np.ndarray) -> np.ndarray:
    """Per run, how far its evaluation curve fell below its best evaluation afterwards (0 where the best is last):
    the report's 'stability', as one number a run."""
    best = returns.argmax(axis=1)
    return np.array([run[i] - run[i:].min() for run, i in zip(returns, best, strict=True)])


def first_standing(g: Group) -> list[int | None]:
    """Per run, the index of its first evaluation in which no episode fell (None: never, or falls not logged)."""
    return [next((i for i, fell in enumerate(run) if fell == 0), None) for run in g.falls]


def table(groups: dict[str, Group]) -> str:
    """Markdown: per group, the final return (mean and IQM, 95% CIs) at the last step all its runs
    evaluated at (a short run cuts its group there: the column says where, with the median training hours
    there), the mean return over those evaluations (the area under the learning curve: how fast it learnt), the
    largest drop of each run's curve after its best (drop_after_best) and when its runs first stood (an
    evaluation without a fall): the median step and hours over the runs that did."""
    lines = ["| configuration | seeds | final step (hours) | final return (mean, 95% CI) | final IQM (95% CI) "
             "| mean over the run (95% CI) | drop after best (mean, 95% CI) | stood (no falls) |",
             "|---|---|---|---|---|---|---|---|"]
    for label, g in groups.items():
        final, area, drop = g.returns[:, -1], g.returns.mean(axis=1), drop_after_best(g.returns)
        lo, hi = bootstrap_ci(final)
        iqm_lo, iqm_hi = bootstrap_ci(final, iqm)
        area_lo, area_hi = bootstrap_ci(area)
        drop_lo, drop_hi = bootstrap_ci(drop)
        lines.append(f"| {label} | {len(final)} | {g.steps[-1]:,.0f} ({np.median(g.hours[:, -1]):.2f} h) | "
                     f"{final.mean():.1f} [{lo:.1f}, {hi:.1f}] | {iqm(final):.1f} [{iqm_lo:.1f}, {iqm_hi:.1f}] | "
                     f"{area.mean():.1f} [{area_lo:.1f}, {area_hi:.1f}] | {drop.mean():.1f} [{drop_lo:.1f}, "
                     f"{drop_hi:.1f}] | {standing(g)} |")
    return "\n".join(lines)


def standing(g: Group) -> str:
    if np.all(g.falls == 0):
        return "no falls in any evaluation"  # a body that cannot fall (Pendulum), or one that never did
    stood = [(g.steps[i], g.hours[run, i]) for run, i in enumerate(first_standing(g)) if i is not None]
    if not stood:
        return f"0 of {len(g.returns)}"
    steps, hours = np.median(np.array(stood), axis=0)
    return f"{len(stood)} of {len(g.returns)}, median {steps:,.0f} steps ({hours:.2f} h)"


def figure(groups: dict[str, Group], out: Path, title: str, against_hours: bool = False) -> Path:
    """Curves against env steps, or with `against_hours` against training wall-clock (at each evaluation the
    median of its runs' hours; the loss curves placed by the same step-to-hours line)."""
    from arise.training.plots import plt, save_figure

    fig, (curves, losses) = plt.subplots(1, 2, figsize=(13, 4.8))
    for label, g in groups.items():
        mean = g.returns.mean(0)
        bands = np.array([bootstrap_ci(g.returns[:, i]) for i in range(g.returns.shape[1])])
        seeds = f"{len(g.returns)} seed" + ("s" if len(g.returns) > 1 else "")
        x, loss_x = g.steps, g.loss_steps
        if against_hours:
            x = np.median(g.hours, axis=0)
            loss_x = np.interp(g.loss_steps, g.steps, x, left=np.nan, right=np.nan)
        line = curves.plot(x, mean, label=f"{label} ({seeds})")[0]
        curves.fill_between(x, bands[:, 0], bands[:, 1], color=line.get_color(), alpha=0.2)
        with warnings.catch_warnings():  # warm-up epochs have no loss in any run
            warnings.simplefilter("ignore", RuntimeWarning)
            loss = np.nanmean(g.critic_loss, axis=0)
        losses.plot(loss_x, loss, color=line.get_color(), linewidth=0.8)
    curves.set_title("evaluation return: mean and 95% bootstrap CI over seeds")
    losses.set_title("critic loss, or PPO's and TRPO's value loss (mean over seeds)")
    losses.set_yscale("log")
    for ax in (curves, losses):
        ax.set_xlabel("training hours (median over seeds)" if against_hours else "environment steps")
        ax.grid(alpha=0.3)
    curves.legend(fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, out, dpi=100)
