"""What both training loops share around their epochs: the off-policy one (loop.py, replayed steps) and the
on-policy one (rollouts.py, rollouts). A run's device, threads and seeds, its counters and result, `run()` (open the
logs, train or only evaluate, close everything, write the plots and video), the evaluation of an epoch, and the part
of a checkpoint that does not depend on how the loop gathers its experience."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from arise.algos import Algorithm
from arise.config import RunConfig
from arise.envs.bodies import BodyProbe
from arise.errors import CheckpointError, CheckpointWriteError
from arise.runtime import ThreadChoice, configure
from arise.training import checkpoint
from arise.training.best import reached
from arise.training.build import check_device, seed_everything
from arise.training.evaluation import Evaluation
from arise.training.evaluator import Evaluator
from arise.training.guards import diverged
from arise.training.rundir import RunLogs, write_final_outputs

# Called after every evaluation with (env step, result): sweeps report to Ray Tune, `arise tune` to Optuna
# (which may stop the run by raising).
EvaluationCallback = Callable[[int, Evaluation], None]
AVERAGE_WINDOW = 100  # episodes in the running average reward


@dataclass
class TrainResult:
    run_dir: Path
    history: list[dict[str, Any]] = field(default_factory=list)  # one row per epoch
    evaluations: list[tuple[int, Evaluation]] = field(default_factory=list)  # (env step, result)

    @property
    def best_mean_return(self) -> float:
        """The best mean return of this call's evaluations (a resume's own only; best.pt's score, over the
        whole run and its held-out episodes, is the checkpoint's best_eval)."""
        return max((e.mean for _, e in self.evaluations), default=float("-inf"))


class RunFrame:
    """A run's frame. A loop subclasses it: its __init__ builds the env, the agent and `probe` between
    `_choose` and `_start_counters`, and it gives `_begin` (restore a checkpoint or start: the first epoch),
    `_train`, `payload` (a checkpoint) and `save_checkpoint`."""

    env: Any
    agent: Algorithm
    probe: BodyProbe | None
    obs_dim: int
    act_dim: int
    logs: RunLogs

    def _choose(self, config: RunConfig, run_dir: Path, on_evaluation: EvaluationCallback | None,
                threads: int | None, reserved: int) -> None:
        """Device, threads and seeds, before anything random is built. `threads`: those the run was begun with,
        which its resume keeps (threads: 0 chooses by the machine's load, and another count would change the
        arithmetic); `reserved`: cores left to the loop's other processes."""
        self.config, self.run_dir, self.on_evaluation = config, run_dir, on_evaluation
        self.device = check_device(config)
        self.threads: ThreadChoice = configure(threads)._replace(
            reason="as the run began with them; set threads=N to choose") if threads and not config.threads \
            else configure(config.threads, reserved=reserved)
        seed_everything(config.seed)

    def _start_counters(self) -> None:
        self.result = TrainResult(self.run_dir)
        self.step = self.episodes = self.nonfinite_logged = 0
        self.evaluator = Evaluator(self.config, self.run_dir)
        self.recent_returns: deque[float] = deque(maxlen=AVERAGE_WINDOW)
        self.started, self.elapsed_before = time.perf_counter(), 0.0
        self.saved_step: int | None = None  # the step of the latest.pt on disk, None before the first

    def run(self, resume: dict[str, Any] | None = None) -> TrainResult:
        """Train (or only evaluate, with train: false); `resume` is a checkpoint of this run. `train()`
        and `resume()` (run.py) call it holding the run directory's lock (runlock.py)."""
        try:
            start_epoch = self._begin(resume)
            self.logs = RunLogs(self.run_dir, self.config, self.probe, self.step if resume else None)
        except BaseException:  # the checkpoint or a log refused: the logs stay as they were, the env goes
            self.env.close()
            raise
        try:
            if self.config.train:
                self._train(start_epoch, resumed=resume is not None)
            else:
                self._log({"epoch": 0, "step": self.step, **self._evaluate()})
        finally:
            self.logs.close()
            self.env.close()
        write_final_outputs(self.config, self.run_dir, self.agent, self.step, curves=bool(self.result.history))
        return self.result

    def _begin(self, resume: dict[str, Any] | None) -> int:
        raise NotImplementedError

    def _train(self, start_epoch: int, resumed: bool) -> None:
        raise NotImplementedError

    def payload(self, epoch: int) -> dict[str, Any]:
        raise NotImplementedError

    def save_checkpoint(self, name: str, epoch: int, built: dict[str, Any] | None = None) -> None:
        raise NotImplementedError

    def elapsed_s(self) -> float:
        """Training wall-clock so far, the time before the run was last resumed included."""
        return self.elapsed_before + time.perf_counter() - self.started

    def is_last_epoch(self, epoch: int) -> bool:
        """The config's last epoch, or the first to end past max_hours."""
        c = self.config
        return epoch == c.epochs - 1 or (c.max_hours > 0 and self.elapsed_s() >= c.max_hours * 3600)

    def end_epoch(self, epoch: int, row: dict[str, float], steps: int, progress: tqdm, nonfinite: int) -> bool:
        """An epoch's end in either loop: its evaluation where due (the last epoch's always), its row logged, the
        progress bar moved by its `steps`, latest.pt where due; returns whether it is the run's last. `nonfinite`:
        the run's count of non-finite values from the simulator, now logged."""
        c = self.config
        last = self.is_last_epoch(epoch)
        if (c.eval_interval and (epoch + 1) % c.eval_interval == 0) or last:
            row.update(self._evaluate(epoch))
            last = self.reached_target() or last
        self._log(row)
        self.nonfinite_logged = nonfinite
        progress.update(steps)
        progress.set_postfix(ret=f"{row['rollout/average_reward']:.1f}", sps=f"{row['time/sps']:.0f}", refresh=False)
        if (epoch + 1) % c.checkpoint_interval == 0 or last:
            self.save_checkpoint(checkpoint.LATEST, epoch + 1)
        if "eval/mean_return" in row and self.on_evaluation is not None:  # after logging: a pruned run keeps it
            self.on_evaluation(self.step, self.result.evaluations[-1][1])
        return last

    def reached_target(self) -> bool:
        """After an evaluation: whether best.pt now meets target_return, so that this epoch is the run's last."""
        best, target = self.evaluator.best, self.config.target_return
        if not reached(best, target):
            return False
        tqdm.write(f"best.pt scores {best.score:.1f} with no falls, at least target_return {target:g}: training "
                   "ends with this epoch")
        return True

    def _progress_bar(self) -> tqdm:
        tqdm.write(str(self.threads))
        count = self.threads.threads
        return tqdm(total=self.config.total_steps, initial=self.step, unit="step", disable=None, dynamic_ncols=True,
                    desc=f"{count} thread{'s' if count > 1 else ''}")

    def _evaluate(self, epoch: int = 0) -> dict[str, float]:
        """This epoch's evaluation columns; empty where the simulator spoiled an episode (training goes on)."""
        evaluation, row = self.evaluator.run(self.agent, self.step, lambda: self.payload(epoch + 1),
                                             lambda name, built: self.save_checkpoint(name, epoch + 1, built))
        if evaluation is not None:
            self.result.evaluations.append((self.step, evaluation))
            self.logs.histograms(self.agent, self.step)
        return row

    def _log(self, row: dict[str, Any]) -> None:
        self.result.history.append(row)
        self.logs.epoch(row)

    def common_payload(self, epoch: int, nonfinite: int) -> dict[str, Any]:
        """A checkpoint's part that both loops write (training/state.py has the schema); a diverged agent stops
        the run here. `nonfinite`: the run's count of non-finite values from the simulator."""
        agent_state = self.agent.state_dict()
        if broken := checkpoint.nonfinite_entries(agent_state):
            raise diverged(self.run_dir, self.step, f"non-finite values in {', '.join(broken[:3])}")
        return {
            "config": self.config.model_dump(), "obs_dim": self.obs_dim, "act_dim": self.act_dim,
            "agent": agent_state, "epoch": epoch, "step": self.step, "episodes": self.episodes,
            "progress": {**self.evaluator.best.record(), "recent_returns": list(self.recent_returns),
                         "elapsed_s": self.elapsed_s(),
                         "nonfinite": nonfinite, "nonfinite_logged": self.nonfinite_logged,
                         "threads": self.threads.threads},
        }

    @contextmanager
    def writing_checkpoint(self, name: str) -> Iterator[None]:
        """Around a checkpoint's writes: a write that fails stops the run in one line that says what is kept; a
        latest.pt written becomes the one on disk (saved_step)."""
        try:
            yield
        except CheckpointWriteError as error:
            raise CheckpointError(f"{error}; {self._what_is_kept()}") from None
        if name == checkpoint.LATEST:
            self.saved_step = self.step

    def _what_is_kept(self) -> str:
        """What survives a checkpoint that could not be written, and how to go on."""
        where = self.run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.LATEST
        if self.saved_step is None:
            return (f"no checkpoint of this run was written yet; its logs are kept in {self.run_dir}; free some "
                    "space (or make the folder writable) and start the run again")
        return (f"the last checkpoint, {where} at step {self.saved_step}, is intact, and so are the logs; free "
                f"some space (or make the folder writable) and go on with: arise train --resume {self.run_dir}")
