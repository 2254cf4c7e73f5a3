"""best.py's choice of best.pt, on made-up episodes (pure logic; test_train covers it on real runs)."""

from arise.errors import SimulatorError
from arise.training.best import BestChoice
from arise.training.evaluation import Episode, Evaluation


def episodes(*returns: float) -> Evaluation:
    return Evaluation([Episode(reward=r, length=1000, terminated=False) for r in returns])


class Player:
    """Plays the held-out episodes a candidate is asked for, recording each request."""

    def __init__(self, *returns: float, fault: bool = False) -> None:
        self.returns, self.fault, self.asked = returns, fault, []

    def __call__(self, count: int, seed: int) -> Evaluation:
        self.asked.append((count, seed))
        if self.fault:
            raise SimulatorError("the simulator returned NaN")
        return episodes(*self.returns[:count])


def test_held_out_episodes_are_played_for_a_candidate_only_and_join_its_score() -> None:
    choice = BestChoice(eval_episodes=2, check_episodes=2, seed=7)
    first = choice.judge(episodes(100, 100), Player(40, 40))
    assert first.best and first.score == 70 and choice.score == 70 and choice.scored_on == (2, 2)
    lucky = Player(0, 0)  # 90 on the evaluation, 0 held out: 45 over both, below best.pt's 70
    verdict = choice.judge(episodes(90, 90), lucky)
    assert not verdict.best and verdict.score == 45 and choice.score == 70
    assert lucky.asked == [(2, 9)]  # the seeds after the evaluation's, as `arise evaluate --seed 9` plays them
    below = Player(500, 500)
    assert not choice.judge(episodes(60, 60), below).best and below.asked == []  # not a candidate: nothing played


def test_a_held_out_fault_leaves_the_evaluation_to_decide() -> None:
    choice = BestChoice(eval_episodes=2, check_episodes=3, seed=0)
    verdict = choice.judge(episodes(10, 20), Player(fault=True))
    assert verdict.best and verdict.held_out is None and "NaN" in verdict.fault
    assert choice.score == 15  # over the evaluation alone; a resume does not score it again (an unbroken run
    assert not choice.stale  # would not): resuming stays exact


def test_rescoring_plays_best_pt_on_the_episodes_candidates_now_get() -> None:
    choice = BestChoice(eval_episodes=1, check_episodes=0, seed=3)
    choice.judge(episodes(80), Player())
    assert choice.score == 80 and not choice.stale
    choice.check_episodes = 3  # a resume turned best_check_episodes on
    assert choice.stale
    best_pt = Player(50, 50, 50)
    line = choice.rescore(best_pt)
    assert best_pt.asked == [(1, 3), (3, 4)] and choice.score == 50 and not choice.stale
    assert "1 evaluation and 3 held-out episodes" in line and "50.0 (recorded 80.0)" in line
    choice.check_episodes, choice.eval_episodes = 0, 2  # turned off again, more evaluation episodes
    assert choice.stale and "2 evaluation and 0 held-out" in choice.rescore(best_pt)
    assert best_pt.asked[2:] == [(2, 3)] and not choice.stale  # no held-out episodes asked for


def fell(*returns: float) -> Evaluation:
    return Evaluation([Episode(reward=r, length=100, terminated=True) for r in returns])


def test_target_return_is_reached_by_a_best_pt_whose_scored_episodes_never_fell() -> None:
    from arise.training.best import reached, reached_in

    choice = BestChoice(eval_episodes=2, check_episodes=2, seed=0)
    choice.judge(episodes(100, 100), lambda count, seed: Evaluation([*fell(90).episodes, *episodes(90).episodes]))
    assert choice.score == 95 and not choice.fall_free and not reached(choice, 50)  # a held-out episode fell
    choice.judge(episodes(120, 120), Player(110, 110))
    assert choice.fall_free and reached(choice, 115) and not reached(choice, 116) and not reached(choice, None)
    choice.judge(episodes(200, 200), Player(fault=True))  # best.pt now, its held-out episodes never played
    assert choice.score == 200 and not choice.fall_free and not reached(choice, 100)
    alone = BestChoice(eval_episodes=2, check_episodes=0, seed=0)
    alone.judge(episodes(10, 20), Player())
    assert alone.fall_free and reached(alone, 15)
    assert reached_in({"best_eval": 15.0, "best_fall_free": True}, 15) and not reached_in({"best_eval": 15.0}, 15)
    assert not reached_in({"best_eval": 15.0, "best_fall_free": True}, None)


def test_with_best_max_falls_a_policy_within_it_beats_a_faster_one_that_falls_more() -> None:
    choice = BestChoice(eval_episodes=2, check_episodes=2, seed=0, max_falls=1)
    choice.judge(episodes(60, 60), Player(60, 60))
    assert choice.score == 60 and choice.falls == 0
    verdict = choice.judge(episodes(100, 100), lambda count, seed: fell(90, 90))  # both held-out episodes fall
    assert not verdict.best and verdict.score == 95 and choice.score == 60  # a higher mean, 2 falls: beyond 1
    one_fall = choice.judge(episodes(80, 80), lambda count, seed: Evaluation([*fell(70).episodes,
                                                                               *episodes(70).episodes]))
    assert one_fall.best and choice.score == 75 and choice.falls == 1  # within 1, the mean decides
    fast = Player(500, 500)
    assert not choice.judge(fell(500, 500), fast).best and fast.asked == []  # 2 falls already: not a candidate
    mean_only = BestChoice(eval_episodes=2, check_episodes=2, seed=0)  # without the key the mean alone decides
    mean_only.judge(episodes(60, 60), Player(60, 60))
    assert mean_only.judge(episodes(100, 100), lambda count, seed: fell(90, 90)).best and mean_only.falls == 2


def test_a_policy_beyond_best_max_falls_is_best_pt_until_one_within_it_comes() -> None:
    choice = BestChoice(eval_episodes=1, check_episodes=0, seed=0, max_falls=0)
    assert choice.judge(fell(30), Player()).best and choice.falls == 1  # the first is best.pt, whatever it does
    assert choice.judge(fell(40), Player()).best  # both beyond: the mean decides
    assert choice.judge(episodes(10), Player()).best and choice.score == 10  # within, below their means
    assert not choice.judge(fell(1000), Player()).best


def test_best_falls_are_kept_in_the_checkpoint_and_an_older_one_without_them_is_scored_again() -> None:
    import pytest

    choice = BestChoice(eval_episodes=1, check_episodes=1, seed=0, max_falls=1)
    choice.judge(episodes(50), lambda count, seed: fell(40))
    record = choice.record()
    assert record == {"best_eval": 45.0, "best_scored_on": [1, 1], "best_fall_free": False, "best_falls": 1}
    restored = BestChoice(eval_episodes=1, check_episodes=1, seed=0, max_falls=1)
    restored.restore(record, [9, 9])
    assert (restored.score, restored.scored_on, restored.falls, restored.stale) == (45.0, (1, 1), 1, False)
    older = {key: value for key, value in record.items() if key != "best_falls"}
    restored.restore(older, [9, 9])
    assert restored.falls is None and restored.stale  # falls needed, not recorded: best.pt plays again
    restored.max_falls = None
    assert not restored.stale  # the mean alone needs no falls
    line = restored.rescore(Player(20, 20))
    assert restored.falls == 0 and "0 falls" in line
    for bad in ({"best_falls": -1}, {"best_falls": 1.5}, {"best_eval": float("nan")}, {"best_scored_on": [1]}):
        with pytest.raises(ValueError):
            restored.restore({**record, **bad}, [1, 1])
