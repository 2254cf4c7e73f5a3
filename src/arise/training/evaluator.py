"""A run's evaluations: deterministic episodes on a fresh simulator, the choice of best.pt, the policies kept
with keep_policies, and each evaluation's metrics row."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from arise.algos import Algorithm
from arise.config import RunConfig
from arise.envs.bodies import EpisodeTracker, make_probe
from arise.envs.registry import make_env
from arise.errors import AriseError, SimulatorError
from arise.training import checkpoint
from arise.training.best import BestChoice, Verdict, reached, reached_error
from arise.training.evaluation import Evaluation, evaluate
from arise.training.policy import load_agent, policy_payload

# Writes a checkpoint: (file name, the payload built for this evaluation)
SaveCheckpoint = Callable[[str, dict[str, Any]], None]


def mean_by_key(records: list[dict[str, float]]) -> dict[str, float]:
    """Per-key mean over episode records (keys missing from some records average over the rest)."""
    keys = {key for record in records for key in record}
    return {key: float(np.mean([r[key] for r in records if key in r])) for key in keys}


class Evaluator:
    def __init__(self, config: RunConfig, run_dir: Path) -> None:
        self.config, self.run_dir = config, run_dir
        self.best = BestChoice(config.eval_episodes, config.best_check_episodes, config.seed,
                               config.best_max_falls)

    def play(self, agent: Algorithm, episodes: int, seed: int) -> Evaluation:
        """`episodes` deterministic episodes of `agent` from `seed` on."""
        # a fresh simulator each time: PyBullet's carries state across resets, and the same policy on the
        # same seeds scored 1,467 and 1,588 at two evaluations of one run (and otherwise than `arise evaluate`)
        env = make_env(self.config.env)
        try:
            return evaluate(agent, env, episodes, seed, EpisodeTracker(make_probe(env)))
        finally:
            env.close()

    def run(self, agent: Algorithm, step: int, payload: Callable[[], dict[str, Any]],
            save: SaveCheckpoint) -> tuple[Evaluation | None, dict[str, float]]:
        """Evaluate `agent` at `step`; a new best (or keep_policies) saves `payload()`. Returns the evaluation and
        its row, (None, {}) where the simulator spoiled an episode (training goes on)."""
        c = self.config
        try:
            evaluation = self.play(agent, c.eval_episodes, c.seed)
        except SimulatorError as error:
            if not c.train:  # evaluating is all this run does
                raise
            tqdm.write(f"warning: {error}; the evaluation at step {step} is skipped")
            return None, {}
        verdict = self.best.judge(evaluation, lambda n, seed: self.play(agent, n, seed)) if c.train \
            else Verdict(False, None, evaluation.mean)
        if verdict.fault:
            tqdm.write(f"warning: {verdict.fault}; the held-out episodes at step {step} are skipped: this "
                       "evaluation alone decides best.pt")
        best, held_out = verdict.best, verdict.held_out
        if best or (c.train and c.keep_policies):
            built = payload()  # once for both files
            if best:
                save(checkpoint.BEST, built)
            if c.keep_policies:
                path = self.run_dir / checkpoint.CHECKPOINT_DIR / "policies" / f"step-{step}.pt"
                checkpoint.save(policy_payload(built), path)
        tqdm.write(f"step {step}: eval {evaluation.summary()}")
        if held_out is not None:
            tqdm.write(f"step {step}: held-out {held_out.summary()}: "
                       f"{'the new best.pt' if best else 'best.pt stays'} (mean of both {verdict.score:.1f})")
        row = {"eval/mean_return": evaluation.mean, "eval/std_return": evaluation.std,
               "eval/mean_length": evaluation.mean_length, "eval/falls": evaluation.falls,
               **({"eval/held_out_return": held_out.mean, "eval/held_out_falls": held_out.falls} if held_out else {}),
               **{f"eval/{k}": v for k, v in mean_by_key([e.metrics for e in evaluation.episodes]).items()}}
        return evaluation, row

    def rescore_best(self) -> None:
        """Where a resume scores candidates on other episodes than best.pt's score is over, best.pt plays them
        now, so the next candidates meet it on the same footing; a ConfigError where it then meets target_return
        (nothing is left to train: the resume checked it on the old score)."""
        path = self.run_dir / checkpoint.CHECKPOINT_DIR / checkpoint.BEST
        if not self.best.stale or not path.is_file():
            return
        try:
            # building its (CPU) networks draws from torch's generator, already restored: this run's must not move
            with torch.random.fork_rng(devices=[]):
                _, agent = load_agent(path)
            print(self.best.rescore(lambda episodes, seed: self.play(agent, episodes, seed)))
        except AriseError as error:  # a damaged best.pt, a simulator fault: best.pt keeps its score
            print(f"warning: best.pt cannot be scored again ({error}); the next candidates are measured against "
                  f"its recorded {self.best.score:.1f}")
        if reached(self.best, self.config.target_return):
            raise reached_error(self.run_dir, self.config.target_return, self.best.score)
