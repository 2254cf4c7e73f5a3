"""`arise milestones`: when a run first stood, walked and reached its threshold, and how best.pt plays held out."""

import csv
import json

import pytest

from arise.cli import EXIT_USER_ERROR, main
from arise.studies.milestones import run_milestones, table, walking_threshold
from arise.training.evaluation import Episode, Evaluation

# (step, hours, mean return, falls, distance m): falls first, then a stand, a walk, a fall again, the threshold
EVALUATIONS = [(25_000, 0.1, 400.0, 10, 0.1), (50_000, 0.2, 5_100.0, 0, 4.0), (75_000, 0.3, 5_600.0, 0, 11.0),
               (100_000, 0.4, 6_300.0, 1, 20.0), (125_000, 0.5, 6_100.0, 0, 18.0)]


def write_run(run, evaluations, env="humanoid-mujoco", seed=7) -> None:
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"env": env, "seed": seed, "eval_episodes": 10,
                                                 "best_check_episodes": 20}))
    with (run / "metrics.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["epoch", "step", "time/elapsed_s", "eval/mean_return", "eval/falls", "eval/distance"])
        writer.writerow([0, 12_500, 1800.0, "", "", ""])  # an epoch without an evaluation
        for i, (step, hours, value, falls, distance) in enumerate(evaluations, start=1):
            writer.writerow([i, step, hours * 3600, value, falls, distance])


def test_each_milestone_is_the_first_evaluation_without_a_fall_that_meets_it(tmp_path) -> None:
    write_run(tmp_path / "run", EVALUATIONS)
    run = run_milestones(tmp_path / "run")
    assert run.threshold == 6000.0 and run.config["seed"] == 7
    assert (run.stood.step, run.walked.step, run.reached.step) == (50_000, 75_000, 125_000)
    assert run.reached.hours == pytest.approx(0.5)
    assert run.best.step == 100_000  # the best evaluation, though it fell once
    assert "| run | 7 | 50k, 0.20 h (5,100, 4.0 m) | 75k, 0.30 h (5,600, 11.0 m) | 125k, 0.50 h (6,100, 18.0 m)" \
        in table([run])
    assert run_milestones(tmp_path / "run", threshold=6200.0).reached is None  # 6,300 fell once


def test_runs_that_never_reach_count_as_never_and_held_out_episodes_decide_a_pass(tmp_path, capsys) -> None:
    write_run(tmp_path / "walks", EVALUATIONS)
    write_run(tmp_path / "stands", EVALUATIONS[:3], seed=8)
    runs = [run_milestones(tmp_path / "walks"), run_milestones(tmp_path / "stands")]
    assert main(["milestones", str(tmp_path)]) == 0  # a sweep's directory: its runs, by name
    assert [row.split(" | ")[0] for row in capsys.readouterr().out.splitlines()[2:4]] == ["| stands", "| walks"]
    text = table(runs)
    assert "| stands | 8 | 50k, 0.20 h (5,100, 4.0 m) | 75k, 0.30 h (5,600, 11.0 m) | not by 75k (0.30 h) |" in text
    assert text.endswith("median hours to the threshold: not reached by half the runs or more")
    assert table(runs[:1]).endswith("median hours to the threshold: 0.50 h")
    up, fell = Episode(6500.0, 1000, False), Episode(5700.0, 900, True)
    held_out = [Evaluation([up, up, up, fell]), Evaluation([up, up, fell, fell])]  # both >= 6,000; 1 and 2 falls
    text = table(runs, held_out, max_falls=1)
    assert text.splitlines()[2].endswith("| 6,300 ± 346, 1 falls | yes |")
    assert text.splitlines()[3].endswith("| 6,100 ± 400, 2 falls | no |")
    assert "1 of 2 pass (at most 1 falls)" in text


def test_thresholds_are_the_bodies_by_short_name_or_gymnasium_id(tmp_path, capsys) -> None:
    assert walking_threshold("Humanoid-v5") == walking_threshold("humanoid-mujoco") == 6000.0
    assert walking_threshold("HumanoidBulletEnv-v0") == 2500.0
    assert walking_threshold("pendulum") is None
    write_run(tmp_path / "walker", EVALUATIONS, env="walker2d")
    assert main(["milestones", str(tmp_path / "walker")]) == EXIT_USER_ERROR
    assert "trains walker2d, which has no walking threshold: give one with --threshold" in capsys.readouterr().err
    (tmp_path / "walker" / "metrics.csv").write_text("epoch,step,time/elapsed_s,eval/mean_return,eval/falls\n")
    assert main(["milestones", str(tmp_path / "walker"), "--threshold", "100"]) == EXIT_USER_ERROR
    assert "metrics.csv' has no epoch yet: give runs that have evaluated" in capsys.readouterr().err


def test_held_out_episodes_are_best_pts_as_arise_evaluate_plays_them_and_never_the_runs_own(tmp_path, capsys) -> None:
    from arise.config import validate
    from arise.training.run import train

    from .test_train import TINY

    run = train(validate({**TINY, "env": "humanoid", "epochs": 2, "best_check_episodes": 2}), tmp_path,
                "humanoid").run_dir
    capsys.readouterr()
    from arise.cli import play_episodes
    from arise.studies.milestones import held_out_cell

    evaluated = held_out_cell(play_episodes(run, "best.pt", 3, 40)[1])  # as `arise evaluate` plays best.pt
    assert main(["milestones", str(run), "--episodes", "3", "--seed", "40", "--threshold=-1e9",
                 "--max-falls", "3"]) == 0
    assert capsys.readouterr().out.splitlines()[2].endswith(f"| {evaluated} | yes |")
    # TINY's seed 5 evaluates on seeds 5 (its one episode) and 6-7 (best.pt's check): a held-out seed there is refused
    assert main(["milestones", str(run), "--episodes", "5", "--seed", "3"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert f"--seed 3 replays episodes '{run}' evaluated on (reset seeds 10005-10007): give a --seed past 7" in err


def test_a_sweeps_run_that_has_not_evaluated_yet_is_left_out_and_named(tmp_path, capsys) -> None:
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    write_run(sweep / "base,seed=1", EVALUATIONS)
    write_run(sweep / "base,seed=2", [])  # just started: one epoch logged, no evaluation
    assert main(["milestones", str(sweep)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "base,seed=2: not evaluated yet, left out"
    assert "| base,seed=1 | 7 |" in out and "| base,seed=2 |" not in out
    assert main(["milestones", str(sweep / "base,seed=2")]) == EXIT_USER_ERROR  # named alone, it must have
    assert "has not evaluated yet" in capsys.readouterr().err
    (sweep / "base,seed=1" / "metrics.csv").unlink()
    (sweep / "base,seed=1" / "metrics.csv").write_text("epoch,step,time/elapsed_s,eval/mean_return,eval/falls\n")
    assert main(["milestones", str(sweep)]) == EXIT_USER_ERROR
    assert f"no run in {sweep} has evaluated yet" in capsys.readouterr().err
