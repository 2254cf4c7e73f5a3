"""A training checkpoint's schema: what `latest.pt` and `best.pt` hold beside the agent, and how a trainer's
counters, progress and random generators are written there and read back.

    config, obs_dim, act_dim, agent            what acting reads (checkpoint.ACTING_KEYS)
    epoch, step, episodes                      where the run stands
    progress: best_eval, best_scored_on, best_fall_free, best_falls, recent_returns, elapsed_s, nonfinite,
              nonfinite_logged, critic_losses, threads (torch's, which a resume keeps)
    rng: torch, action_space, episode_start (the env's generator before the episode's reset, its seed, whether it
         was done), cuda on a GPU
    memory_step                                the step of the replay memory saved beside it (memory.pt), if any
"""

from __future__ import annotations

from collections import deque
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any, Protocol

import torch

from arise.algos import Algorithm
from arise.config import RunConfig
from arise.envs.bodies import EpisodeTracker
from arise.envs.registry import NonFiniteGuard
from arise.errors import CheckpointError
from arise.replay import ReplayBuffer
from arise.runtime import ThreadChoice
from arise.training import checkpoint
from arise.training.evaluator import Evaluator
from arise.training.guards import CriticLossWatch


class Trainer(Protocol):
    """What a checkpoint saves of a trainer (training/loop.py) and a resume restores, by name."""

    config: RunConfig
    run_dir: Path
    device: str
    obs_dim: int
    act_dim: int
    agent: Algorithm
    env: Any  # the training env, in this process or a child (fast/env_process.py)
    memory: ReplayBuffer
    min_memory: int  # transitions needed before updates
    tracker: EpisodeTracker
    evaluator: Evaluator
    critic_watch: CriticLossWatch
    guard: NonFiniteGuard
    threads: ThreadChoice
    step: int
    episodes: int
    recent_returns: deque[float]
    elapsed_before: float
    started: float
    nonfinite_logged: int
    episode_start: tuple[Any, ...]
    saved_step: int | None

    def common_payload(self, epoch: int, nonfinite: int) -> dict[str, Any]: ...

    def writing_checkpoint(self, name: str) -> AbstractContextManager[None]: ...


def payload(trainer: Trainer, epoch: int) -> dict[str, Any]:
    """What a checkpoint holds, the replay memory aside; a diverged agent stops the run here."""
    t = trainer
    contents = t.common_payload(epoch, nonfinite=t.guard.count)
    contents["progress"]["critic_losses"] = list(t.critic_watch.losses)
    contents["rng"] = {"torch": torch.get_rng_state(), "action_space": t.env.action_space.np_random.bit_generator.state,
                       "episode_start": t.episode_start,
                       # SAC's sampling and TD3's target noise draw from the GPU's generator on a GPU
                       **({"cuda": torch.cuda.get_rng_state()} if t.device.startswith("cuda") else {})}
    return contents


def save(trainer: Trainer, name: str, epoch: int, built: dict[str, Any] | None = None) -> None:
    """Write checkpoints/<name>, and with save_buffer the replay memory beside latest.pt. A diverged agent is
    never saved: the checkpoints on disk stay its last healthy ones. `built`: this epoch's payload, if built."""
    contents = dict(built or payload(trainer, epoch))  # a copy: the memory stamp below is this file's own
    directory = trainer.run_dir / checkpoint.CHECKPOINT_DIR
    memory = directory / checkpoint.MEMORY
    with trainer.writing_checkpoint(name):
        if name == checkpoint.LATEST and trainer.config.save_buffer:
            # its own file, written first and stamped: a kill between the two writes leaves a latest.pt
            # whose stamp does not match, and restore refills instead of pairing the wrong memory
            checkpoint.save({"step": trainer.step, "memory": trainer.memory.state_dict()}, memory)
            contents["memory_step"] = trainer.step
        elif name == checkpoint.LATEST:  # save_buffer turned off on resume: an old memory.pt is never used again
            memory.unlink(missing_ok=True)
        checkpoint.save(contents, directory / name)


def restore_counters(trainer: Trainer, saved: dict[str, Any]) -> dict[str, Any]:
    """Counters, progress and random generators from a checkpoint; returns its progress. Raises
    KeyError/TypeError/ValueError where one is missing or of the wrong kind."""
    t = trainer
    progress = saved["progress"]  # the counters are whole numbers: the resume checked them
    t.step, t.episodes = saved["step"], saved["episodes"]
    # checkpoints before the record: the settings in force when they were written (a resume that had turned
    # best_check_episodes on kept the evaluation-only score: such a best.pt is not scored again)
    config = saved["config"]
    t.evaluator.best.restore(progress, [config["eval_episodes"], config.get("best_check_episodes", 0)])
    t.recent_returns.extend(float(value) for value in progress["recent_returns"])
    t.elapsed_before = float(progress["elapsed_s"])
    # max_nonfinite holds for the whole run (checkpoints before these counts were saved: from zero)
    t.guard.count = int(progress.get("nonfinite", 0))
    t.nonfinite_logged = int(progress.get("nonfinite_logged", 0))
    rng = saved["rng"]
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and t.device.startswith("cuda"):
        torch.cuda.set_rng_state(rng["cuda"])
    t.env.action_space.np_random.bit_generator.state = rng["action_space"]
    t.episode_start = rng["episode_start"]
    t.saved_step = t.step
    return progress


def saved_memory(run_dir: Path, saved: dict[str, Any]) -> dict[str, Any] | None:
    """The replay memory saved with this checkpoint: inline (older checkpoints) or memory.pt with the
    checkpoint's stamp; None when there is none."""
    if "memory" in saved:
        return saved["memory"]
    path = run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.MEMORY
    if saved.get("memory_step") is None or not path.is_file():
        return None
    try:
        contents = checkpoint.load(path)
    except CheckpointError:  # the networks are fine: go on without the memory
        print(f"the replay memory '{path}' is unreadable: not used")
        return None
    except MemoryError:  # the file is fine: going on without it would cost the learning
        raise CheckpointError(f"the replay memory '{path}' ({path.stat().st_size / 1e9:.2f} GB) does not fit in "
                              "this machine's free memory: free some and resume again, or move the file away "
                              "to resume without it") from None
    if contents.get("step") != saved["memory_step"] or not isinstance(contents.get("memory"), dict):
        print(f"the replay memory '{path}' is from step {contents.get('step')}, the checkpoint from step "
              f"{saved['memory_step']}: not used")
        return None
    return contents["memory"]
