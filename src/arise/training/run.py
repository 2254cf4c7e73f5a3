"""The entry points: train() a new run, resume() one from its latest checkpoint. Each validates everything
before it writes, and holds the run directory's lock while it trains."""

from __future__ import annotations

from pathlib import Path

from arise.config import ALGORITHM_NAMES, ON_POLICY, READ_ONLY_BY, RunConfig, ignored_keys, is_whole_number, validate
from arise.errors import ConfigError
from arise.training import runlock
from arise.training.build import resolve_precision
from arise.training.frame import EvaluationCallback, TrainResult
from arise.training.logs import run_config_path
from arise.training.loop import Trainer
from arise.training.resume import resumable
from arise.training.rollouts import OnPolicyTrainer
from arise.training.rundir import new_run_dir, refuse_if_used


def train(config: RunConfig, runs_root: str | Path = Path("runs"), name: str | None = None,
          on_evaluation: EvaluationCallback | None = None) -> TrainResult:
    """Validate everything, then run. Errors before the loop leave no files behind."""
    if not isinstance(config, RunConfig):
        raise ConfigError(f"train() takes a RunConfig (load_config builds one), not a {type(config).__name__}")
    ignored = ignored_keys(config)  # of the keys it was given, before they are all set by validating again
    config = validate(config.model_dump(), source="config")  # again: model_copy(update=...) skips validation
    config = resolve_precision(config)
    run_dir = new_run_dir(config, Path(runs_root), name)
    trainer = trainer_class(config)(config, run_dir, on_evaluation)  # all checked before a directory is made
    running = False
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with runlock.training(run_dir):
            refuse_if_used(run_dir)  # again, locked: another process may have begun there meanwhile
            if ignored:
                settings = ", ".join(f"{key} (a {'/'.join(ALGORITHM_NAMES[a] for a in READ_ONLY_BY[key])} setting)"
                                     for key in ignored)
                print(f"note: {ALGORITHM_NAMES[config.algorithm]} does not read {settings}; remove "
                      f"{'them' if len(ignored) > 1 else 'it'} from the config")
            if config.weights_path and not config.load_weights:  # kept in params.json while training from scratch
                print(f"note: weights_path '{config.weights_path}' is not loaded because load_weights is false; "
                      "set load_weights true to start from it")
            running = True  # from here run() closes the env itself
            return trainer.run()
    finally:
        if not running:  # refused (busy, used meanwhile): no simulator left behind
            trainer.env.close()


def resume(run_dir: str | Path, overrides: list[str] | None = None,
           on_evaluation: EvaluationCallback | None = None) -> TrainResult:
    """Continue a run from its latest checkpoint, in the same directory (`arise train --resume`).
    Overrides may change how long it runs (epochs) or how it logs, not what it learns."""
    run_dir = Path(run_dir)
    config_path = run_config_path(run_dir)
    with runlock.training(run_dir):  # before reading the checkpoint: a trainer there may still write a newer one
        config, saved = resumable(run_dir, config_path, overrides)
        config = resolve_precision(config)  # where an override asks for auto
        threads = saved["progress"].get("threads") if isinstance(saved["progress"], dict) else None
        trainer = trainer_class(config)(config, run_dir, on_evaluation, resuming=True,
                          threads=threads if is_whole_number(threads) and threads > 0 else None)
        return trainer.run(resume=saved)


def trainer_class(config: RunConfig) -> type[Trainer] | type[OnPolicyTrainer]:
    """The loop of the config's algorithm: replayed steps (loop.py) or rollouts (rollouts.py)."""
    return OnPolicyTrainer if config.algorithm in ON_POLICY else Trainer
