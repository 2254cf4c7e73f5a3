"""Resuming a run from its latest checkpoint: what a resume may change, the checks that refuse a checkpoint
that is not this run's (or is damaged) before anything is written, and restoring a trainer from it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from arise.config import (
    RunConfig,
    differing_keys,
    is_whole_number,
    load,
    read_json,
    retired_in_effect,
    validate,
    without_retired,
)
from arise.envs.bodies import stored_component_names
from arise.errors import CheckpointError, ConfigError
from arise.training import checkpoint, state
from arise.training.best import BestChoice, reached_error, reached_in
from arise.training.build import new_memory, stored_weights
from arise.training.state import Trainer

# What a resume may change that leaves what a run learns alone, so that sweeps and seed bands ignore it too:
# precision is arithmetic, and the tolerances and the time budget change what is learnt only where they stop it
RESUMABLE_BOOKKEEPING = {"epochs", "plot", "render", "eval_interval", "eval_episodes", "best_check_episodes",
                         "best_max_falls", "checkpoint_interval", "threads", "save_buffer", "keep_policies",
                         "description", "precision", "max_nonfinite", "critic_loss_limit", "max_hours",
                         "target_return"}
# ... and what it may change that does change what is learnt, from the resume on: runs differing in it differ
# (the learning rates are set afresh every epoch, so a resume may lower them to settle a long run)
RESUMABLE_LEARNING = {"reward_weights", "upright_weight", "actor_learning_rate", "critic_learning_rate",
                      "lr_decay_milestones", "lr_decay_factor", "env_process", "mirror_augmentation", "symmetry_loss"}
RESUMABLE_CHANGES = RESUMABLE_BOOKKEEPING | RESUMABLE_LEARNING
DAMAGED_CHECKPOINT_FIX = "it is damaged; restore checkpoints/latest.pt from a copy, or start a new run"


def resumable(run_dir: Path, config_path: Path, overrides: list[str] | None) -> tuple[RunConfig, dict[str, Any]]:
    """The config to go on with (config.json with the overrides) and the latest checkpoint, each checked: a
    ConfigError or CheckpointError, in one line, where the run cannot go on as asked."""
    stored = read_json(config_path)
    config = load(without_retired(stored), overrides, source=str(config_path))
    directory = run_dir / checkpoint.CHECKPOINT_DIR
    if not (directory / checkpoint.LATEST).is_file():
        best = (f"; to go on from its {checkpoint.BEST}, copy it to {checkpoint.LATEST}"
                if (directory / checkpoint.BEST).is_file() else "")
        raise CheckpointError(f"{run_dir} has no {checkpoint.CHECKPOINT_DIR}/{checkpoint.LATEST} (no checkpoint "
                              f"written yet, or it was moved){best}; or start the run again")
    saved = checkpoint.load(run_dir, needs=checkpoint.TRAINING_KEYS)
    if not isinstance(saved["config"], dict):
        raise CheckpointError(f"the checkpoint of {run_dir} holds no config (a {type(saved['config']).__name__}): "
                              f"{DAMAGED_CHECKPOINT_FIX}")
    if retired := retired_in_effect({**saved["config"], **stored}):
        raise ConfigError(f"{run_dir} was trained with {', '.join(retired)}, which arise no longer has: it cannot "
                          "go on as it was; start a new run (its policies still evaluate and export)")
    if isinstance(saved["agent"], dict) and "anchor_updates_left" in saved["agent"]:
        raise ConfigError(f"the checkpoint of {run_dir} was written while a memory-less resume held the policy near "
                          "a trailing copy of itself (resume_anchor), which arise no longer has: resume from a "
                          "checkpoint of the run before it, or start a new run")
    trained = validate(without_retired(saved["config"]), source=f"config stored in {run_dir}")
    changed = differing_keys(config, trained, RESUMABLE_CHANGES)
    if changed & {"algorithm", "env"} and not overrides_touch(overrides, changed & {"algorithm", "env"}):
        raise CheckpointError(f"the checkpoint of {run_dir} was trained with another env or algorithm than its "
                              "config.json says: it is not this run's checkpoint (or config.json was edited)")
    if edited := {key for key in changed if not overrides_touch(overrides, {key})}:
        raise ConfigError(f"{config_path} gives {', '.join(sorted(edited))} other than its checkpoint "
                          "was trained with: the file was edited; undo that, or start a new run to change them")
    if changed:
        raise ConfigError(f"--resume cannot change {', '.join(sorted(changed))}: only "
                          f"{', '.join(sorted(RESUMABLE_CHANGES))}; start a new run instead")
    if broken := checkpoint.nonfinite_entries(saved["agent"]):  # arise never saves one: the file was changed
        raise CheckpointError(f"the checkpoint of {run_dir} holds NaN/inf in {', '.join(broken[:3])}: "
                              f"{DAMAGED_CHECKPOINT_FIX}")
    for counter in ("epoch", "step", "episodes"):  # the step decides which logged rows a resume keeps
        if not is_whole_number(value := saved[counter]) or value < 0:
            raise CheckpointError(f"the checkpoint of {run_dir} has no whole {counter} count (got {value!r}): "
                                  f"{DAMAGED_CHECKPOINT_FIX}")
    if config.epochs <= (done := saved["epoch"]):
        raise ConfigError(f"{run_dir} has trained {done} epochs (its checkpoint's); give --set epochs=N with "
                          f"N > {done} to train on")
    if reached_in(saved["progress"], config.target_return) and not rescored(saved, config, trained):
        raise reached_error(run_dir, config.target_return, saved["progress"]["best_eval"])
    return config, saved


def rescored(saved: dict[str, Any], config: RunConfig, trained: RunConfig) -> bool:
    """Whether the resume scores best.pt again (on the episodes candidates now get: Evaluator.rescore_best), so
    that the checkpoint's record of it no longer decides target_return."""
    best = BestChoice(config.eval_episodes, config.best_check_episodes, config.seed, config.best_max_falls)
    try:
        best.restore(saved["progress"], [trained.eval_episodes, trained.best_check_episodes])
    except (KeyError, TypeError, ValueError):  # restore_counters names what is damaged
        return False
    return best.stale


def overrides_touch(overrides: list[str] | None, keys: set[str]) -> bool:
    """Whether any --set override names one of `keys`."""
    return any(pair.partition("=")[0].strip() in keys for pair in overrides or [])


def restore(trainer: Trainer, saved: dict[str, Any]) -> int:
    """Continue `trainer` from a checkpoint of its run; returns the epoch to start at."""
    t, c = trainer, trainer.config
    checkpoint.load_agent_state(t.agent, saved["agent"], f"the checkpoint of {t.run_dir} does not fit its config's "
                                "networks", "it is not this run's checkpoint")
    try:  # before any file is written: the step decides which logged rows are kept
        progress = state.restore_counters(t, saved)
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as error:
        raise CheckpointError(f"the checkpoint of {t.run_dir} has malformed counters or random generator "
                              f"states ({checkpoint.mismatch(error)}): {DAMAGED_CHECKPOINT_FIX}") from None
    memory = state.saved_memory(t.run_dir, saved)
    if memory is not None:
        try:
            t.memory.load_state_dict(memory)
        except (KeyError, ValueError, TypeError, IndexError) as error:  # the networks are fine: go on without it
            print(f"the replay memory of {t.run_dir} does not fit this run ({checkpoint.mismatch(error)}): not used")
            t.memory = new_memory(c, t.obs_dim, t.act_dim, len(stored_component_names(t.env.probe)))
            memory = None  # none of a half-loaded one
    if memory is not None:  # the same critics on the same memory: their recent losses still hold
        t.critic_watch.losses.extend(progress.get("critic_losses", []))
        saved_weights = saved["config"].get("reward_weights") or {}
        saved_upright = float(saved["config"].get("upright_weight") or 0.0)
        if (c.reward_weights or {}) != saved_weights or c.upright_weight != saved_upright:
            _reweigh_memory(t, saved_weights, saved_upright)
    t.evaluator.rescore_best()
    if memory is None:  # a checkpoint without its memory: gather transitions with the policy before updating
        t.min_memory = max(c.batch_size, c.warm_up)
        print(f"resuming without the replay memory: {t.min_memory} transitions with the policy "
              "before updates continue")
    return int(saved["epoch"])


def _reweigh_memory(trainer: Trainer, saved_weights: dict[str, float], saved_upright: float) -> None:
    """A resume that changes reward_weights or upright_weight: the stored rewards take the new weights too, not only
    those stored from now on (else a 1M memory would mix the two for 1M steps)."""
    t = trainer
    probe = t.tracker.probe
    change = (stored_weights(t.config.reward_weights or {}, t.config.upright_weight, probe)
              - stored_weights(saved_weights, saved_upright, probe))
    reweighed = t.memory.reweigh(t.config.reward_multiply * change)
    unknown = len(t.memory) - reweighed
    kept = f"; {unknown} saved before the memory kept them keep the old weights" if unknown else ""
    print(f"reward weights changed: the replay memory's {reweighed} stored rewards take the new weights{kept}")
