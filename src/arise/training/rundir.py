"""The run directory: its name, its logs (config.json, metrics.csv, episodes.csv, TensorBoard events), and the
plots and video written when the run ends."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from arise.algos import Algorithm
from arise.config import ALGORITHM_NAMES, RunConfig, dump
from arise.envs.bodies import BodyProbe, metric_names
from arise.errors import ConfigError
from arise.training import runlock
from arise.training.logs import (
    ALGORITHM_FIELDS,
    EPISODE_FIELDS,
    EPOCH_FIELDS,
    CsvLog,
    TensorBoardLog,
    replace_rows,
    rows_up_to,
)

METRICS, EPISODES = "metrics.csv", "episodes.csv"


def new_run_dir(config: RunConfig, runs_root: Path, name: str | None) -> Path:
    """A fresh run directory; refuses one that already holds anything."""
    env = config.env.rpartition(":")[2].replace("/", "-")  # "module:EnvId" or "Namespace/EnvId": one plain folder
    name = name or f"{env}-{config.algorithm}-s{config.seed}-{datetime.now():%Y%m%d-%H%M%S}"
    if Path(name).is_absolute() or ".." in Path(name).parts:
        raise ConfigError(f"--name '{name}' leaves the runs directory: give a plain name (use --runs-dir for where)")
    if runs_root.exists() and not runs_root.is_dir():
        raise ConfigError(f"--runs-dir '{runs_root}' is a file: give a directory")
    run_dir = runs_root / name
    refuse_if_used(run_dir)
    return run_dir


def refuse_if_used(run_dir: Path) -> None:
    if run_dir.exists() and runlock.holds_anything(run_dir):
        raise ConfigError(f"run directory '{run_dir}' already exists and is not empty; choose another "
                          "--name (nothing in it was touched)")


class RunLogs:
    """metrics.csv (a row per epoch), episodes.csv (a row per training episode) and TensorBoard's events. A
    resume from step N keeps the rows up to N: both files are read (and so checked) before anything is
    written, so that a damaged one stops the resume with every file as it was."""

    def __init__(self, run_dir: Path, config: RunConfig, probe: BodyProbe | None, resumed_at: int | None) -> None:
        kept = {name: rows_up_to(run_dir / name, "step", resumed_at) for name in (METRICS, EPISODES)
                } if resumed_at is not None else {}
        (run_dir / "plots").mkdir(parents=True, exist_ok=True)
        dump(config, run_dir / "config.json")
        for name, rows in kept.items():
            if rows is not None:
                replace_rows(run_dir / name, rows)
        body = metric_names(probe)
        self.metrics = CsvLog(run_dir / METRICS, [
            *EPOCH_FIELDS, *ALGORITHM_FIELDS.get(config.algorithm, []),
            *(["train/symmetry_error"] if config.trains_symmetry_loss else []), *(f"rollout/{m}" for m in body),
            *(f"eval/{m}" for m in body)])
        self.episodes = CsvLog(run_dir / EPISODES, [*EPISODE_FIELDS, *body])
        self.tensorboard = TensorBoardLog(run_dir / "tb") if config.plot in ("tensorboard", "tensorflow", "all") \
            else None

    def epoch(self, row: dict[str, Any]) -> None:
        self.metrics.write(row)
        if self.tensorboard:
            self.tensorboard.write(row, row["step"])

    def histograms(self, agent: Algorithm, step: int) -> None:
        """The networks' weights and biases (the report's fig. 13), beside an evaluation."""
        if self.tensorboard:
            self.tensorboard.histograms(network_tensors(agent), step)

    def close(self) -> None:
        self.metrics.close()
        self.episodes.close()
        if self.tensorboard:
            self.tensorboard.close()


def network_tensors(agent: Algorithm) -> dict[str, np.ndarray]:
    """Every layer's weights and biases, e.g. 'actor/body.0.weight' (for the report's fig. 13)."""
    tensors, state = {}, agent.state_dict()
    for net in ("actor", "critic"):
        for name, value in state.get(net, {}).items():
            if name.endswith(("weight", "bias")):
                tensors[f"{net}/{name}"] = value.detach().cpu().numpy()
    return tensors


def write_final_outputs(config: RunConfig, run_dir: Path, agent: Algorithm, step: int, curves: bool) -> None:
    """The learning curve and weight histograms (plot matplotlib/all, where `curves`: rows were logged), and a
    video of one episode (render)."""
    if config.plot in ("matplotlib", "all") and curves:
        from arise.training.plots import learning_curve, weight_histograms

        title = f"{ALGORITHM_NAMES[config.algorithm]} on {config.env}"
        learning_curve(run_dir / METRICS, run_dir / "plots" / "learning_curve.png", title)
        weight_histograms(network_tensors(agent), run_dir / "plots" / "weights.png",
                          f"{title}: weights and biases after {step} steps")
    if config.render:
        from arise.training.video import record_episode

        recording = record_episode(agent, config.env, run_dir / "videos" / "final.gif", seed=config.seed)
        tqdm.write(f"video {recording.summary()}")
