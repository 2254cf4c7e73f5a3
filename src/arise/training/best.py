"""Which evaluated policy best.pt holds: the one with the highest mean return over the evaluation's episodes
and, with `best_check_episodes: N`, N held-out ones, played only for a candidate (an evaluation that beats
best.pt's score): on the PyBullet humanoid a best.pt with no falls on its 10 evaluation seeds fell in 4 of 30
others, so one lucky seed set should not pick it. With `best_max_falls: K`, falls come first: a policy that fell
in at most K of the episodes it was scored on beats one that fell in more, whatever their means (a fall costs a
60-episode mean little, so the mean alone trades falls for speed); the mean decides between two on the same side
of K.

target_return reads best.pt's record: `no_falls` (none of a policy's scored episodes fell) is kept as
BestChoice.fall_free, `meets` is the target test on a score and that flag, `reached` asks it of a BestChoice and
`reached_in` of a checkpoint's progress."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from arise.config import is_whole_number
from arise.errors import ConfigError, SimulatorError
from arise.training.evaluation import Evaluation

# Plays (episodes, first seed) of one policy deterministically, as `arise evaluate --episodes --seed` does
Play = Callable[[int, int], Evaluation]


def mean_over(evaluation: Evaluation, held_out: Evaluation | None) -> float:
    """The mean return over an evaluation's episodes and the held-out ones played with it."""
    return Evaluation(evaluation.episodes + (held_out.episodes if held_out else [])).mean


def no_falls(evaluation: Evaluation, held_out: Evaluation | None, check_episodes: int) -> bool:
    """Whether none of a policy's scored episodes fell, its held-out ones played where `check_episodes` asks."""
    if check_episodes and held_out is None:
        return False
    return evaluation.falls == 0 and (held_out is None or held_out.falls == 0)


def falls_over(evaluation: Evaluation, held_out: Evaluation | None) -> int:
    """The falls over an evaluation's episodes and the held-out ones played with it."""
    return evaluation.falls + (held_out.falls if held_out else 0)


def meets(score: object, fall_free: object, target: float | None) -> bool:
    """Whether a best.pt scored `score` (none of its episodes fallen where `fall_free` is True) meets target_return."""
    return target is not None and fall_free is True and isinstance(score, int | float) and score >= target


def reached(best: BestChoice, target: float | None) -> bool:
    """Whether best.pt meets target_return."""
    return meets(best.score, best.fall_free, target)


def reached_in(progress: object, target: float | None) -> bool:
    """reached() from a checkpoint's progress (one written before best_fall_free was recorded: not reached)."""
    return isinstance(progress, dict) and meets(progress.get("best_eval"), progress.get("best_fall_free"), target)


def reached_error(run_dir: object, target: float, score: float) -> ConfigError:
    """Why a run that has met its target_return does not resume."""
    return ConfigError(f"{run_dir} has reached its target_return {target:g} (best.pt scores {score:.1f} with no "
                       "falls): give --set target_return=R with a higher R, or null, to train on")


@dataclass
class Verdict:
    """What an evaluation decided about best.pt."""

    best: bool  # the evaluated policy becomes best.pt
    held_out: Evaluation | None  # the held-out episodes played for it (None: not a candidate, none asked, a fault)
    score: float  # its mean over the evaluation and those held-out episodes (the evaluation's alone without them)
    fault: str | None = None  # why the held-out episodes were not played to the end


class BestChoice:
    """best.pt's score, and the settings it was scored under, across an evaluation's verdicts and resumes."""

    def __init__(self, eval_episodes: int, check_episodes: int, seed: int, max_falls: int | None = None) -> None:
        self.eval_episodes, self.check_episodes, self.seed = eval_episodes, check_episodes, seed
        self.max_falls = max_falls
        self.score = float("-inf")
        self.scored_on = self.scoring  # (eval_episodes, best_check_episodes) when best.pt was scored
        self.fall_free = False  # no episode best.pt was scored on fell (the held-out ones played, where asked)
        self.falls: int | None = None  # falls over the episodes best.pt was scored on (None: not recorded)

    @property
    def scoring(self) -> tuple[int, int]:
        """The episodes a candidate is scored on under the current settings."""
        return self.eval_episodes, self.check_episodes

    def rank(self, score: float, falls: int | None) -> tuple[bool, float]:
        """What best.pt's choice compares: within best_max_falls first (where it is set), then the mean."""
        within = self.max_falls is not None and falls is not None and falls <= self.max_falls
        return within, score

    def judge(self, evaluation: Evaluation, play: Play) -> Verdict:
        """Whether the policy that played `evaluation` (and plays `play`'s episodes) becomes best.pt."""
        best_rank = self.rank(self.score, self.falls)
        if not self.rank(evaluation.mean, evaluation.falls) > best_rank:  # held-out episodes add falls, never remove
            return Verdict(False, None, evaluation.mean)
        held_out, fault = None, None
        if self.check_episodes:
            try:  # as `arise evaluate --seed <seed + eval_episodes>` plays them: the seeds after the evaluation's
                held_out = play(self.check_episodes, self.seed + self.eval_episodes)
            except SimulatorError as error:  # the evaluation stands, and decides alone
                fault = str(error)
        score, falls = mean_over(evaluation, held_out), falls_over(evaluation, held_out)
        best = self.rank(score, falls) > best_rank
        if best:  # a held-out fault is no reason to score it again on resume: an unbroken run would not
            self.score, self.scored_on, self.falls = score, self.scoring, falls
            self.fall_free = no_falls(evaluation, held_out, self.check_episodes)
        return Verdict(best, held_out, score, fault)

    @property
    def stale(self) -> bool:
        """Whether best.pt was scored on other episodes than a candidate now is (a resume changed
        best_check_episodes or eval_episodes), or its falls are needed and were not recorded."""
        return self.scored_on != self.scoring or (self.max_falls is not None and self.falls is None)

    def rescore(self, play: Play) -> str:
        """Score best.pt, whose episodes `play` plays, as a candidate is now; a line that says so. A
        SimulatorError leaves the score as it was."""
        evaluation = play(self.eval_episodes, self.seed)
        held_out = play(self.check_episodes, self.seed + self.eval_episodes) if self.check_episodes else None
        recorded, self.score = self.score, mean_over(evaluation, held_out)
        self.scored_on, self.fall_free = self.scoring, no_falls(evaluation, held_out, self.check_episodes)
        self.falls = falls_over(evaluation, held_out)
        return (f"best.pt scored again on {self.eval_episodes} evaluation and {self.check_episodes} held-out "
                f"episodes, as candidates now are: {self.score:.1f} (recorded {recorded:.1f}), {self.falls} falls")

    def record(self) -> dict[str, object]:
        """best.pt's part of a checkpoint's progress."""
        return {"best_eval": self.score, "best_scored_on": list(self.scored_on), "best_fall_free": self.fall_free,
                "best_falls": self.falls}

    def restore(self, progress: dict[str, object], scored_on_before: list[int]) -> None:
        """best.pt's score from a checkpoint's progress; `scored_on_before`: the episodes a checkpoint from before
        best_scored_on was recorded scored on. Raises ValueError where an entry is of the wrong kind."""
        score = progress["best_eval"]
        if not isinstance(score, int | float) or math.isnan(score):
            raise ValueError(f"best_eval {score!r} is not a return")
        scored_on = progress.get("best_scored_on") or scored_on_before
        if not (isinstance(scored_on, list) and len(scored_on) == 2 and all(is_whole_number(n) for n in scored_on)):
            raise ValueError(f"best_scored_on {scored_on!r} is not two episode counts")
        falls = progress.get("best_falls")
        if falls is not None and not (is_whole_number(falls) and falls >= 0):
            raise ValueError(f"best_falls {falls!r} is not a count of episodes")
        self.score, self.scored_on = float(score), (int(scored_on[0]), int(scored_on[1]))
        self.fall_free = progress.get("best_fall_free") is True  # an older checkpoint's best.pt: not known fall-free
        self.falls = None if falls is None else int(falls)  # an older checkpoint's: scored again where needed
