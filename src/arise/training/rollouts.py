"""The on-policy training loop (PPO, TRPO): collect a rollout, update, evaluate, log, checkpoint.

An epoch is one rollout, `steps` env steps shared by n_envs envs (vector_envs.py; steps / n_envs each, RL Zoo's
n_steps), then one update of the algorithm on it, then the epoch's evaluation, metrics.csv row and checkpoint where
they are due (eval_interval, checkpoint_interval count epochs, as off-policy). A time limit (truncation) bootstraps
from the value of the episode's final observation, a fall (termination) does not (algos/onpolicy.py: gae).

Checkpoints fall between rollouts. Beside the agent (networks, optimisers, observation statistics, its generator),
they hold the reward scaler (normalize_reward), torch's generator, and each env's episode in progress as its replay
(the generator before its reset and the actions since): a resume replays those episodes, checks that each arrives
at the observation the checkpoint holds, and goes on bit for bit on CPU. Where a simulator does not replay (one that
keeps state across resets), its envs start new episodes and the run says so.
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from arise.algos import OnPolicyAlgorithm, make_algorithm
from arise.algos.onpolicy import Rollout, gae
from arise.config import RunConfig
from arise.errors import CheckpointError, SimulatorError
from arise.training import checkpoint
from arise.training.build import load_agent_weights
from arise.training.evaluator import mean_by_key
from arise.training.frame import EvaluationCallback, RunFrame
from arise.training.resume import DAMAGED_CHECKPOINT_FIX
from arise.training.reward_scale import ReturnScaler
from arise.training.vector_envs import body_probe, vector_env

EPISODE_KEYS = ("episode_reward", "episode_length", "fell")  # beside the body's metrics in an episode's record


class OnPolicyTrainer(RunFrame):
    """One on-policy run's pieces; `run()` (frame.py) executes it. Built fully (and so validated) before any file is
    written."""

    def __init__(self, config: RunConfig, run_dir: Path, on_evaluation: EvaluationCallback | None = None,
                 resuming: bool = False, threads: int | None = None) -> None:
        """`threads`: the torch threads the run began with, which its resume keeps (as the off-policy loop's)."""
        # async envs step in processes of their own
        self._choose(config, run_dir, on_evaluation, threads, reserved=1 if config.vector_env == "async" else 0)
        self.probe = body_probe(config.env)  # checks the env's name before any child process starts
        self.env = vector_env(config)
        try:
            self._build(config, resuming)
        except BaseException:  # a refusal (weights) leaves no simulator behind
            self.env.close()
            raise

    def _build(self, config: RunConfig, resuming: bool) -> None:
        self.obs_dim = int(np.prod(self.env.single_observation_space.shape))
        self.act_dim = int(np.prod(self.env.single_action_space.shape))
        self.agent: OnPolicyAlgorithm = make_algorithm(config.model_copy(update={"device": self.device}),
                                                       self.obs_dim, self.act_dim, config.seed)
        if config.load_weights and not resuming:  # a resume's own checkpoint replaces them
            load_agent_weights(self.agent, str(config.weights_path), self.obs_dim, self.act_dim)
        self.scaler = ReturnScaler(config.n_envs, config.gamma) if config.normalize_reward else None
        self._start_counters()
        self.nonfinite = 0  # the simulator's non-finite values, counted by the envs' episodes
        self.obs = np.zeros((config.n_envs, self.obs_dim))

    def _begin(self, resume: dict[str, Any] | None) -> int:
        return self._restore(resume) if resume else self._start()

    def _start(self) -> int:
        self.obs, _ = self.env.reset(seed=self.config.seed)  # env i from seed + i
        self.agent.observe(self.obs)
        return 0

    # --- the loop --------------------------------------------------------------------------------
    def _train(self, start_epoch: int, resumed: bool) -> None:
        """`resumed`: nothing to do for it here, _restore replayed the envs' episodes in progress."""
        c = self.config
        progress = self._progress_bar()
        for epoch in range(start_epoch, c.epochs):
            epoch_start = time.perf_counter()
            rollout, finished, reward = self._collect()
            if self.nonfinite > c.max_nonfinite:
                raise self._too_many_nonfinite()
            collected = time.perf_counter()
            losses = self.agent.update(rollout)
            row = self._epoch_row(epoch, time.perf_counter() - epoch_start, finished, reward, losses)
            row["time/rollout_s"], row["time/update_s"] = collected - epoch_start, time.perf_counter() - collected
            if self.end_epoch(epoch, row, c.steps, progress, self.nonfinite):
                break
        progress.close()

    def _collect(self) -> tuple[Rollout, list[dict[str, float]], float]:
        """One rollout: steps / n_envs steps of every env. Returns it with its finished episodes' records and the
        env reward it collected."""
        c, n = self.config, self.config.n_envs
        length, begin = c.steps // n, self.step
        obs = np.empty((length, n, self.obs_dim), dtype=np.float32)  # NumPy while collecting: cheap to write a row
        actions = np.empty((length, n, self.act_dim), dtype=np.float32)
        log_probs, values, rewards, final_values = (np.zeros((length, n), dtype=np.float32) for _ in range(4))
        terminated, truncated = (np.zeros((length, n), dtype=bool) for _ in range(2))
        collected = 0.0
        for t in range(length):
            sample = self.agent.explore(self.obs)
            # kept before the step: the observations may be a view of the buffer the vector env writes next
            obs[t], actions[t], log_probs[t], values[t] = sample
            clipped = np.clip(sample.actions, -1.0, 1.0)  # the env boundary scales [-1, 1] to its range
            next_obs, reward, term, trunc, info = self.env.step(clipped)
            self.step += n
            collected += float(reward.sum())
            learnt = reward * c.reward_multiply
            rewards[t] = self.scaler(learnt, term | trunc) if self.scaler else learnt
            terminated[t], truncated[t] = term, trunc
            self.agent.observe(next_obs)  # the statistics first, as VecNormalize: final observations use them
            if trunc.any():  # a time limit: the episode would go on from its final observation
                final_values[t, trunc] = self.agent.values(np.stack(info["final_obs"][trunc]))
            self.obs = next_obs
        following = np.concatenate([values[1:], self.agent.values(self.obs)[None]])
        next_values, ended = np.where(truncated, final_values, following), terminated | truncated
        advantages = gae(*map(torch.from_numpy, (rewards, values, next_values, terminated, ended)), c.gamma,
                         c.gae_lambda)
        flat = [*map(torch.from_numpy, (obs, actions, log_probs, values))]
        flat += [advantages, advantages + flat[3]]  # the value net's targets: advantages + values
        rollout = Rollout(*(part.reshape(length * n, *part.shape[2:]).to(self.device) for part in flat))
        return rollout, self._finished_episodes(begin, ended), collected

    def _finished_episodes(self, begin: int, ended: np.ndarray) -> list[dict[str, float]]:
        """The rollout's finished episodes, in the order they ended, written to episodes.csv."""
        per_env = [deque(records) for records in self.env.call("take_finished")]
        finished = []
        for t, index in np.argwhere(ended).tolist():  # row-major: by step, then by env
            record = per_env[index].popleft()
            self.episodes += 1
            self.nonfinite += int(record.pop("nonfinite"))
            self.recent_returns.append(record["episode_reward"])
            self.logs.episodes.write({"episode": self.episodes, "step": begin + (t + 1) * self.config.n_envs,
                                      "return": record["episode_reward"], "length": record["episode_length"],
                                      "terminated": int(record["fell"]), **record})
            finished.append(record)
        return finished

    # --- evaluate, log, checkpoint ---------------------------------------------------------------
    def _epoch_row(self, epoch: int, elapsed: float, finished: list[dict[str, float]], reward: float,
                   losses: dict[str, float]) -> dict[str, Any]:
        c = self.config
        return {
            "epoch": epoch, "step": self.step,
            "time/elapsed_s": self.elapsed_s(),
            "time/sps": c.steps / elapsed if elapsed > 0 else float("nan"),
            "rollout/epoch_reward": reward, "rollout/reward_per_action": reward / c.steps,
            "rollout/episodes": len(finished), "rollout/nonfinite": self.nonfinite - self.nonfinite_logged,
            "rollout/average_reward": float(np.mean(self.recent_returns)) if self.recent_returns else float("nan"),
            **{f"rollout/{key}": value for key, value in mean_by_key(finished).items()},
            **{f"train/{key}": value for key, value in losses.items()},
            **self.agent.schedule(),
        }

    def payload(self, epoch: int) -> dict[str, Any]:
        """What a checkpoint holds (state.py's schema, as the off-policy loop's, with the envs' replays)."""
        contents = self.common_payload(epoch, nonfinite=self.nonfinite)
        contents["rng"] = {"torch": torch.get_rng_state(), "envs": list(self.env.call("replay_record")),
                           "obs": torch.from_numpy(np.array(self.obs))}
        contents["reward_scaler"] = self.scaler.state_dict() if self.scaler else None
        return contents

    def save_checkpoint(self, name: str, epoch: int, built: dict[str, Any] | None = None) -> None:
        """checkpoints/<name>, atomically; a diverged agent is never saved."""
        with self.writing_checkpoint(name):
            checkpoint.save(built or self.payload(epoch), self.run_dir / checkpoint.CHECKPOINT_DIR / name)

    def _too_many_nonfinite(self) -> SimulatorError:
        return SimulatorError(
            f"{self.config.env} returned non-finite values {self.nonfinite} times (each ended its episode); the run "
            f"stopped at step {self.step} with its logs and last checkpoint kept; to tolerate more: arise train "
            f"--resume {self.run_dir} --set max_nonfinite={2 * self.config.max_nonfinite + 10}")

    # --- resume ----------------------------------------------------------------------------------
    def _restore(self, saved: dict[str, Any]) -> int:
        """Continue from a checkpoint of this run (resume.resumable checked its config); returns the epoch."""
        checkpoint.load_agent_state(self.agent, saved["agent"], f"the checkpoint of {self.run_dir} does not fit its "
                                    "config's networks", "it is not this run's checkpoint")
        try:
            records, obs = self._restore_counters(saved)
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as error:
            raise CheckpointError(f"the checkpoint of {self.run_dir} has malformed counters or random generator "
                                  f"states ({checkpoint.mismatch(error)}): {DAMAGED_CHECKPOINT_FIX}") from None
        self.obs = np.stack(self.env.call("replay", records))
        if not np.array_equal(self.obs, obs):
            print(f"warning: {self.config.env} did not replay its episodes in progress to the checkpoint's states (a "
                  "simulator that keeps state across resets): its envs start new episodes, and the run goes on "
                  "otherwise than it would have")
            self.obs, _ = self.env.reset(seed=self.config.seed + self.step)
        self.evaluator.rescore_best()
        return int(saved["epoch"])

    def _restore_counters(self, saved: dict[str, Any]) -> tuple[list[dict[str, Any]], np.ndarray]:
        """Counters, progress, generators and the reward scaler; returns the envs' replays and observations."""
        progress, rng = saved["progress"], saved["rng"]
        self.step, self.episodes = saved["step"], saved["episodes"]
        self.evaluator.best.restore(progress, progress["best_scored_on"])  # written by every on-policy checkpoint
        self.recent_returns.extend(float(value) for value in progress["recent_returns"])
        self.elapsed_before = float(progress["elapsed_s"])
        self.nonfinite, self.nonfinite_logged = int(progress["nonfinite"]), int(progress["nonfinite_logged"])
        torch.set_rng_state(rng["torch"])
        if self.scaler is not None:
            self.scaler.load_state_dict(saved["reward_scaler"])
        records, obs = rng["envs"], rng["obs"].numpy()
        if len(records) != self.config.n_envs or obs.shape != (self.config.n_envs, self.obs_dim):
            raise ValueError(f"{len(records)} envs' replays and observations {tuple(obs.shape)} for "
                             f"{self.config.n_envs} envs of {self.obs_dim} observations")
        self.saved_step = self.step
        return records, obs
