import numpy as np
import pytest

from arise.config import read_json, validate
from arise.errors import ConfigError
from arise.training.logs import read_csv
from arise.training.loop import Trainer
from arise.training.run import train

TINY = {"env": "pendulum", "epochs": 3, "steps": 100, "warm_up": 50, "batch_size": 32, "actor_layers": [16, 16],
        "critic_layers": [16, 16], "eval_interval": 1, "eval_episodes": 1, "plot": "none", "seed": 5}


def test_run_directory_holds_config_metrics_checkpoints_and_plots(tmp_path) -> None:
    result = train(validate({**TINY, "plot": "all"}), tmp_path, "run")
    run = tmp_path / "run"
    for path in ("config.json", "metrics.csv", "episodes.csv", "checkpoints/latest.pt", "checkpoints/best.pt",
                 "plots/learning_curve.png"):
        assert (run / path).is_file(), path
    assert any((run / "tb").iterdir())  # TensorBoard events
    columns = read_csv(run / "metrics.csv")
    assert columns["step"] == [100, 200, 300]
    for key in ("train/critic_loss", "train/actor_loss", "train/q_mean", "time/sps", "eval/mean_return",
                "rollout/episode_length", "rollout/reward_per_action", "rollout/average_reward"):
        assert np.all(np.isfinite(columns[key])), key
    # epochs are the report's 100-step episodes (reset: true): every epoch ends one episode
    assert read_csv(run / "episodes.csv")["length"] == [100, 100, 100]
    assert len(result.evaluations) == 3


def test_sac_runs_log_their_temperature_and_entropy_to_the_csv(tmp_path) -> None:
    config = {**TINY, "algorithm": "sac", "epochs": 2, "warm_up": 150, "alpha_learning_rate": 0.05}
    train(validate(config), tmp_path, "s")
    columns = read_csv(tmp_path / "s" / "metrics.csv")
    alpha, entropy = columns["train/alpha"], columns["train/entropy"]
    assert np.isnan(alpha[0]) and np.isnan(entropy[0])  # warm-up: no updates yet
    assert 0 < alpha[1] < 1 and np.isfinite(entropy[1])  # initial_alpha 1 falls towards the target entropy
    train(validate(TINY), tmp_path, "d")
    assert "train/alpha" not in read_csv(tmp_path / "d" / "metrics.csv")  # DDPG has no temperature


def test_same_seed_gives_identical_losses(tmp_path) -> None:
    first = train(validate(TINY), tmp_path, "one").history
    second = train(validate(TINY), tmp_path, "two").history
    other = train(validate({**TINY, "seed": 6}), tmp_path, "three").history
    losses = [[row["train/critic_loss"], row["train/actor_loss"]] for row in first]
    assert losses == [[row["train/critic_loss"], row["train/actor_loss"]] for row in second]
    assert losses != [[row["train/critic_loss"], row["train/actor_loss"]] for row in other]


def test_updates_start_after_warm_up(tmp_path) -> None:
    history = train(validate({**TINY, "warm_up": 150}), tmp_path, "w").history
    assert "train/critic_loss" not in history[0]  # steps 1-100: all warm-up
    assert "train/critic_loss" in history[1]


def test_episodes_continue_across_epochs_without_reset(tmp_path) -> None:
    train(validate({**TINY, "reset": False, "epochs": 5}), tmp_path, "r")
    assert read_csv(tmp_path / "r" / "episodes.csv")["length"] == [200, 200]  # Pendulum's own time limit


def test_reward_multiply_scales_stored_not_logged_rewards(tmp_path) -> None:
    config = validate({**TINY, "reward_multiply": 0.1, "epochs": 1})
    trainer = Trainer(config, tmp_path / "m")
    trainer.run()
    logged = read_csv(tmp_path / "m" / "episodes.csv")["return"][0]
    assert trainer.memory.rewards[:100].sum() == pytest.approx(0.1 * logged, rel=1e-4)


def test_reward_weights_reweigh_the_stored_components_not_the_logged_return(tmp_path) -> None:
    # the PyBullet humanoid's random actions fall within ~30 steps: several episodes, all in the memory
    config = validate({**TINY, "env": "humanoid", "epochs": 1, "warm_up": 100, "reward_multiply": 0.1,
                       "reward_weights": {"progress": 3, "alive": 0.5}})
    trainer = Trainer(config, tmp_path / "w")
    trainer.run()
    episodes = read_csv(tmp_path / "w" / "episodes.csv")
    logged, progress, alive = (sum(episodes[key]) for key in ("return", "reward_progress", "reward_alive"))
    assert len(episodes["return"]) > 1 and abs(progress) > 0.01
    stored = trainer.memory.rewards[:len(trainer.memory)].sum()
    assert stored == pytest.approx(0.1 * (logged + 2 * progress - 0.5 * alive), rel=1e-4)


def test_a_resume_that_changes_reward_weights_weighs_the_memorys_rewards_anew(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    from arise.training.run import resume

    def stored(run_dir) -> tuple[np.ndarray, np.ndarray]:  # rewards, and the components of each (alive, progress...)
        memory = checkpoint.load(run_dir, checkpoint.MEMORY)["memory"]
        return memory["rewards"].numpy(), memory["components"].numpy()

    train(validate({**TINY, "env": "humanoid", "epochs": 1, "warm_up": 100, "reward_multiply": 0.1,
                    "save_buffer": True, "reward_weights": {"progress": 3}}), tmp_path, "r")
    rewards, components = stored(tmp_path / "r")
    np.testing.assert_allclose(rewards, 0.1 * components[:, :5] @ [1, 3, 1, 1, 1], rtol=1e-5, atol=1e-6)
    resumed = resume(tmp_path / "r", ["epochs=2", 'reward_weights={"progress": 1.5, "alive": 0.5}'])  # not refused
    assert resumed.history[-1]["step"] == 200
    assert read_json(tmp_path / "r" / "config.json")["reward_weights"] == {"progress": 1.5, "alive": 0.5}
    assert "the replay memory's 100 stored rewards take the new weights" in capsys.readouterr().out
    rewards, components = stored(tmp_path / "r")  # the 100 stored before the resume too, not only the new ones
    assert len(rewards) == 200 and abs(components[:, 1]).sum() > 0.1
    np.testing.assert_allclose(rewards, 0.1 * components[:, :5] @ [0.5, 1.5, 1, 1, 1], rtol=1e-5, atol=1e-6)
    # the torso's uprightness, cos(tilt) - 1, kept beside the components: upright_weight adds it, in a resume too
    assert np.all(components[:, 5] <= 0) and components[:, 5].min() < -0.01
    resume(tmp_path / "r", ["epochs=3", "upright_weight=2"])
    rewards, components = stored(tmp_path / "r")
    assert len(rewards) == 300 and "the replay memory's 200 stored rewards take the new weights" in \
        capsys.readouterr().out
    np.testing.assert_allclose(rewards, 0.1 * components @ [0.5, 1.5, 1, 1, 1, 2], rtol=1e-5, atol=1e-6)


def test_upright_weight_needs_a_torso(tmp_path) -> None:
    with pytest.raises(ConfigError, match="upright_weight needs a body with a torso, and pendulum has none"):
        Trainer(validate({**TINY, "upright_weight": 1.0}), tmp_path / "p")


@pytest.mark.parametrize(("env", "hint"), [("humanoid", "its components: alive, progress"),
                                           ("pendulum", "it reports no reward components")])
def test_reward_weights_must_name_the_bodys_components(tmp_path, env: str, hint: str) -> None:
    with pytest.raises(ConfigError, match=f"reward_weights names speed, not a reward component of {env} .*{hint}"):
        Trainer(validate({**TINY, "env": env, "reward_weights": {"speed": 2}}), tmp_path / env)


@pytest.mark.parametrize(("reset", "ends"), [(True, [99, 199, 299]), (False, [199])])
def test_memory_knows_where_episodes_end_for_n_step_returns(tmp_path, reset: bool, ends: list[int]) -> None:
    # the report's reset ends an episode at each epoch (100 steps) with no time limit of its own to say so
    trainer = Trainer(validate({**TINY, "reset": reset, "n_step": 3}), tmp_path / "n")
    trainer.run()
    memory = trainer.memory
    assert np.flatnonzero(memory.truncated[:300] + memory.terminated[:300]).tolist() == ends
    batch = memory.gather(np.array([98, 99]))
    assert batch.discounts.tolist() == pytest.approx([0.99 ** 2, 0.99] if reset else [0.99 ** 3, 0.99 ** 3])


def test_run_names_stay_inside_the_runs_directory(tmp_path) -> None:
    for name in ("../escape", str(tmp_path / "absolute")):
        with pytest.raises(ConfigError, match="leaves the runs directory"):
            train(validate(TINY), tmp_path / "runs", name)
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="is a file: give a directory"):
        train(validate(TINY), tmp_path / "file", "run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing written


def test_evaluations_log_how_many_episodes_fell(tmp_path, capsys) -> None:
    from arise.cli import main

    run = train(validate({**TINY, "env": "inverted-pendulum", "epochs": 1, "eval_episodes": 3}), tmp_path, "run")
    metrics = read_csv(run.run_dir / "metrics.csv")
    lengths = [episode.length for episode in run.evaluations[-1][1].episodes]
    assert metrics["eval/falls"] == [sum(length < 1000 for length in lengths)] == [3]  # untrained: it tips over
    capsys.readouterr()
    assert main(["status", str(run.run_dir)]) == 0
    assert ", falls 3" in capsys.readouterr().out


def test_csv_logs_reopened_after_a_kill_never_run_rows_together(tmp_path) -> None:
    from arise.errors import AriseError
    from arise.training.logs import CsvLog, read_csv, rows_up_to

    path = tmp_path / "metrics.csv"
    path.write_text("step,value\n1,0.5\n2,0.")  # killed while writing row 2
    log = CsvLog(path, ["step", "value"])
    log.write({"step": 2, "value": 0.25})
    log.close()
    assert path.read_text() == "step,value\n1,0.5\n2,0.25\n"
    assert read_csv(str(path)) == {"step": [1, 2], "value": [0.5, 0.25]}  # a path given as text, as a user may
    path.write_text("epoch,st\n")  # a header cut short
    with pytest.raises(AriseError, match="has no step column"):
        rows_up_to(path, "step", 1)


def test_an_evaluation_scores_a_policy_as_a_fresh_simulator_does(tmp_path) -> None:
    # PyBullet carries solver state across resets: evaluated on one long-lived env, the same policy and
    # seeds scored differently from one evaluation to the next, and otherwise than `arise evaluate`
    from arise.envs.registry import make_env
    from arise.training.evaluation import evaluate
    from arise.training.policy import load_agent

    config = validate({"algorithm": "sac", "env": "humanoid", "epochs": 3, "steps": 200, "warm_up": 10_000,
                       "actor_layers": [16, 16], "critic_layers": [16, 16], "eval_interval": 1, "eval_episodes": 3,
                       "plot": "none", "seed": 3})
    result = train(config, tmp_path, "r")  # all warm-up: the policy never changes
    scores = [evaluation.returns.tolist() for _, evaluation in result.evaluations]
    assert len(scores) == 3 and scores[0] == scores[1] == scores[2]
    agent = load_agent(tmp_path / "r")[1]
    assert evaluate(agent, make_env("humanoid"), 3, config.seed).returns.tolist() == scores[0]


def test_best_check_episodes_choose_best_pt_on_evaluation_and_held_out_episodes(tmp_path) -> None:
    from arise.envs.registry import make_env
    from arise.training import checkpoint
    from arise.training.evaluation import evaluate
    from arise.training.policy import load_agent

    config = validate({**TINY, "seed": 6, "best_check_episodes": 2})
    run = train(config, tmp_path, "run").run_dir
    metrics = read_csv(run / "metrics.csv")
    best, best_step = -np.inf, None
    for step, mean, held_out in zip(metrics["step"], metrics["eval/mean_return"], metrics["eval/held_out_return"],
                                    strict=True):
        assert np.isnan(held_out) == (mean <= best)  # the held-out episodes are played exactly for a candidate
        if not np.isnan(held_out):
            score = (mean * config.eval_episodes + held_out * 2) / (config.eval_episodes + 2)
            if score > best:
                best, best_step = score, int(step)
    alone_step = int(metrics["step"][int(np.argmax(metrics["eval/mean_return"]))])
    assert alone_step != best_step  # this seed's run is one where the held-out episodes change the choice
    assert checkpoint.load(run, "best.pt", needs=("step",))["step"] == best_step
    _, agent = load_agent(run, "best.pt")  # the logged held-out return is `arise evaluate --seed <seed + 1>`'s
    env = make_env("pendulum")
    try:
        held_out = evaluate(agent, env, 2, config.seed + config.eval_episodes).mean
    finally:
        env.close()
    logged = metrics["eval/held_out_return"][list(metrics["step"]).index(best_step)]
    assert held_out == pytest.approx(logged, rel=1e-5)
    from arise.training.status import run_status

    best_line = next(line for line in run_status(run).splitlines() if "best evaluation" in line)
    assert best_line.startswith("  best evaluation (best.pt): ") and f"at {best_step} steps" in best_line
    assert f"held out {logged:.1f}" in best_line


def test_a_resume_that_turns_best_check_on_scores_best_pt_on_the_held_out_episodes_too(tmp_path, capsys) -> None:
    import shutil

    import torch

    from arise.envs.registry import make_env
    from arise.training import checkpoint
    from arise.training.evaluation import evaluate
    from arise.training.policy import load_agent
    from arise.training.run import resume

    # SAC: its exploration draws from torch's generator, which loading best.pt must leave alone
    run = train(validate({**TINY, "algorithm": "sac", "seed": 6}), tmp_path, "run").run_dir  # best.pt: evaluation alone
    unchanged = shutil.copytree(run, tmp_path / "unchanged")
    _, agent = load_agent(run, "best.pt")
    env = make_env("pendulum")
    try:  # the evaluation's seed and the two after it (Pendulum keeps nothing across resets: one env will do)
        both = evaluate(agent, env, TINY["eval_episodes"] + 2, 6).mean
    finally:
        env.close()
    capsys.readouterr()
    resume(run, ["epochs=4", "best_check_episodes=2"])
    assert f"held-out episodes, as candidates now are: {both:.1f}" in capsys.readouterr().out
    progress = checkpoint.load(run, "latest.pt", needs=("progress",))["progress"]
    assert progress["best_scored_on"] == [TINY["eval_episodes"], 2]
    resume(unchanged, ["epochs=4"])  # rescoring changes which policy best.pt holds, never what the run learns
    trained = [checkpoint.load(path, "latest.pt", needs=("agent",))["agent"] for path in (run, unchanged)]
    for part in ("actor", "critic"):
        for name, tensor in trained[0][part].items():
            assert torch.equal(tensor, trained[1][part][name]), f"{part}.{name}"
    resume(run, ["epochs=5"])  # scored on these episodes already: not again
    assert "scored again" not in capsys.readouterr().out
    resume(run, ["epochs=6", "best_check_episodes=0"])  # turned off: scored on the evaluation alone again
    assert "scored again on 1 evaluation and 0 held-out episodes" in capsys.readouterr().out


def tiny_of(algorithm: str, **values):
    """TINY's Pendulum run with `values`, for DDPG (the replayed loop) or PPO (rollouts)."""
    values = {**TINY, **values}
    if algorithm == "ppo":
        values |= {"algorithm": "ppo", "steps": 64, "n_envs": 2, "batch_size": 32, "n_epochs": 1, "warm_up": 0}
    return validate(values)


@pytest.mark.parametrize("algorithm", ["ddpg", "ppo"])
def test_max_hours_ends_the_run_with_the_first_epoch_past_it_and_a_resume_may_give_it_more(
        tmp_path, algorithm: str) -> None:
    from arise.studies.sweep import status
    from arise.training import checkpoint
    from arise.training.run import resume

    config = tiny_of(algorithm, epochs=5, eval_interval=0, checkpoint_interval=10, max_hours=1e-9)
    train(config, tmp_path, "r")
    run = tmp_path / "r"
    columns = read_csv(run / "metrics.csv")
    assert len(columns["step"]) == 1 and np.isfinite(columns["eval/mean_return"][0])  # evaluated, as a last epoch
    assert checkpoint.load(run)["epoch"] == 1 and status(run, config) == "done"  # a sweep counts it finished
    from arise.training.status import run_status

    assert "h of training of its 1e-09 h budget" in run_status(run) and "h to go" not in run_status(run)
    resume(run, ["max_hours=0"])  # the budget lifted: on to its epochs
    assert len(read_csv(run / "metrics.csv")["step"]) == 5 and checkpoint.load(run)["epoch"] == 5


@pytest.mark.parametrize("algorithm", ["ddpg", "ppo"])
def test_target_return_ends_the_run_once_best_pt_reaches_it_without_a_fall(tmp_path, capsys, algorithm: str) -> None:
    from arise.errors import ConfigError
    from arise.studies.sweep import status
    from arise.training import checkpoint
    from arise.training.run import resume

    config = tiny_of(algorithm, epochs=4, checkpoint_interval=10, target_return=-1e6)  # Pendulum never falls
    train(config, tmp_path, "r")
    run = tmp_path / "r"
    assert len(read_csv(run / "metrics.csv")["step"]) == 1 and checkpoint.load(run)["epoch"] == 1
    assert "at least target_return -1e+06: training ends with this epoch" in capsys.readouterr().out
    assert status(run, config) == "done"  # a sweep counts it finished
    from arise.training.status import run_status

    assert "target_return -1e+06: reached (best.pt " in run_status(run)
    assert "h to go" not in run_status(run)  # its epochs left are never trained
    with pytest.raises(ConfigError, match=r"has reached its target_return -1e\+06 .* or null, to train on"):
        resume(run)
    capsys.readouterr()
    with pytest.raises(ConfigError, match=r"has reached its target_return -1e\+06"):  # scored again: still met
        resume(run, ["best_check_episodes=2"])
    assert "best.pt scored again on 1 evaluation and 2 held-out episodes" in capsys.readouterr().out
    resume(run, ["target_return=null"])  # lifted: on to its epochs
    assert len(read_csv(run / "metrics.csv")["step"]) == 4 and checkpoint.load(run)["epoch"] == 4


def test_a_resume_that_scores_best_pt_again_trains_on_where_it_no_longer_meets_target_return(tmp_path) -> None:
    from arise.training import checkpoint
    from arise.training.run import resume

    config = validate({**TINY, "env": "humanoid", "epochs": 2, "steps": 50, "warm_up": 20, "target_return": -1e6})
    run = train(config, tmp_path, "r").run_dir  # an untrained humanoid falls in every episode
    latest = run / "checkpoints" / "latest.pt"
    payload = checkpoint.load(latest)
    payload["progress"]["best_fall_free"] = True  # as if its scored episodes had not fallen: the target met
    checkpoint.save({k: v for k, v in payload.items() if k != "format"}, latest)
    with pytest.raises(ConfigError, match="has reached its target_return"):
        resume(run, ["epochs=3"])
    resume(run, ["epochs=3", "best_check_episodes=1"])  # scored again: it falls, so training goes on
    progress = checkpoint.load(run)["progress"]
    assert checkpoint.load(run)["epoch"] == 3 and progress["best_fall_free"] is False
    assert progress["best_scored_on"] == [TINY["eval_episodes"], 1]


def test_target_return_waits_for_a_best_pt_that_does_not_fall(tmp_path) -> None:
    from arise.training import checkpoint

    config = validate({**TINY, "env": "humanoid", "epochs": 2, "steps": 50, "warm_up": 20, "target_return": -1e6,
                       "best_max_falls": 0})
    train(config, tmp_path, "r")  # an untrained humanoid falls in every episode
    assert checkpoint.load(tmp_path / "r")["epoch"] == 2
    progress = checkpoint.load(tmp_path / "r")["progress"]
    assert progress["best_fall_free"] is False and progress["best_falls"] == TINY["eval_episodes"]
    from arise.training.status import run_status

    assert "target_return -1e+06: not yet (best.pt " in run_status(tmp_path / "r")
    assert run_status(tmp_path / "r").endswith(", some of its scored episodes fell)")
    latest = tmp_path / "r" / "checkpoints" / "latest.pt"
    payload = checkpoint.load(latest)
    del payload["progress"]  # as a checkpoint written without its progress record
    checkpoint.save({k: v for k, v in payload.items() if k != "format"}, latest)
    assert run_status(tmp_path / "r").endswith("target_return -1e+06: not recorded in latest.pt (it has no progress "
                                                "record)")
