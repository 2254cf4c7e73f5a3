"""The NaN/inf guard: bad transitions never reach the memory, and a persistent fault stops the run cleanly."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from arise.cli import EXIT_USER_ERROR, main
from arise.config import validate
from arise.errors import CheckpointError, DivergedError, SimulatorError
from arise.training import checkpoint
from arise.training.evaluation import EVAL_SEED_OFFSET
from arise.training.logs import read_csv
from arise.training.loop import Trainer
from arise.training.policy import load_agent
from arise.training.run import resume

FAULTY_ID = "arise-test/FaultyPendulum-v0"


class InjectNonFinite(gym.Wrapper):
    """A real Pendulum whose every `period`-th step reports NaN in the observation or inf as reward."""

    def __init__(self, env: gym.Env, period: int) -> None:
        super().__init__(env)
        self.period, self.calls = period, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.calls += 1
        if self.calls % self.period == 0:
            if (self.calls // self.period) % 2:
                obs = obs.copy()
                obs[1] = np.nan
            else:
                reward = np.inf
        return obs, reward, terminated, truncated, info


if FAULTY_ID not in gym.registry:
    gym.register(FAULTY_ID, entry_point=lambda period=40, render_mode=None: InjectNonFinite(
        gym.make("Pendulum-v1", render_mode=render_mode), period))

class InfOnReset(gym.Wrapper):
    """A real Pendulum whose every `period`-th reset reports inf in the observation."""

    def __init__(self, env: gym.Env, period: int) -> None:
        super().__init__(env)
        self.period, self.resets = period, 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.resets += 1
        if self.resets % self.period == 0:
            obs = obs.copy()
            obs[0] = np.inf
        return obs, info


RESET_IDS = {period: f"arise-test/InfOnResetPendulum{period}-v0" for period in (1, 2)}
for period, env_id in RESET_IDS.items():
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda period=period, render_mode=None: InfOnReset(
            gym.make("Pendulum-v1", render_mode=render_mode), period))

class InfOnResetWhen(gym.Wrapper):
    """A real Pendulum whose reset reports inf in the observation wherever `bad(seed, obs)` holds: a fault the
    simulator repeats whenever the same reset is replayed, as a deterministic one would."""

    def __init__(self, env: gym.Env, bad) -> None:
        super().__init__(env)
        self.bad = bad

    def reset(self, *, seed=None, **kwargs):
        obs, info = self.env.reset(seed=seed, **kwargs)
        if self.bad(seed, obs):
            obs = obs.copy()
            obs[0] = np.inf
        return obs, info


FAST_RESET_ID = "arise-test/InfOnFastResetPendulum-v0"  # whenever it starts spinning fast
# resets with the seeds after the first evaluation seed (EVAL_SEED_OFFSET): for seed 0 and one evaluation
# episode, the held-out episodes of best_check_episodes
HELD_OUT_FAULT_ID = "arise-test/InfOnHeldOutSeedsPendulum-v0"
for env_id, bad in ((FAST_RESET_ID, lambda seed, obs: obs[2] > 0.5),
                    (HELD_OUT_FAULT_ID, lambda seed, obs: seed is not None and seed > EVAL_SEED_OFFSET)):
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda bad=bad, render_mode=None: InfOnResetWhen(
            gym.make("Pendulum-v1", render_mode=render_mode), bad))

TINY = {"env": FAULTY_ID, "epochs": 3, "steps": 100, "warm_up": 50, "batch_size": 16, "actor_layers": [8, 8],
        "critic_layers": [8, 8], "eval_episodes": 1, "plot": "none"}


def test_nonfinite_transitions_are_dropped_and_counted(tmp_path) -> None:
    trainer = Trainer(validate({**TINY, "max_nonfinite": 100}), tmp_path / "run")
    trainer.run()
    stored = len(trainer.memory)
    assert stored == 300 - 7  # 300 steps, every 40th dropped
    for array in (trainer.memory.obs, trainer.memory.next_obs, trainer.memory.rewards):
        assert np.all(np.isfinite(array[:stored]))
    assert sum(read_csv(tmp_path / "run" / "metrics.csv")["rollout/nonfinite"]) == 7


def test_a_persistent_fault_stops_the_run_and_keeps_its_data(tmp_path, capsys) -> None:
    with pytest.raises(SimulatorError, match=r"non-finite .* 3 times .* --set max_nonfinite=14"):
        Trainer(validate({**TINY, "max_nonfinite": 2}), tmp_path / "run").run()
    assert (tmp_path / "run" / "checkpoints" / "latest.pt").is_file()
    assert (tmp_path / "run" / "config.json").is_file()
    code = main(["train", "--runs-dir", str(tmp_path), "--name", "cli", "--set", f"env={FAULTY_ID}",
                 "--set", "max_nonfinite=0", "--set", "epochs=1", "--set", "plot=none"])
    assert code == EXIT_USER_ERROR
    assert "returned non-finite" in capsys.readouterr().err


def test_the_stop_message_fix_resumes_the_run_with_more_tolerance(tmp_path) -> None:
    run_dir = tmp_path / "run"
    with pytest.raises(SimulatorError):
        Trainer(validate({**TINY, "max_nonfinite": 2}), run_dir).run()
    result = resume(run_dir, ["max_nonfinite=14"])  # what the message says to run
    assert result.history[-1]["step"] == TINY["epochs"] * TINY["steps"]  # to the end, the stopped epoch finished
    metrics = read_csv(run_dir / "metrics.csv")
    assert metrics["step"] == [100, 200, 300]
    # every fault of the run is in its rows, the three before the stop too: one each 40 env steps, the env
    # made anew (its count from 0) at the resume from step 120
    assert metrics["rollout/nonfinite"] == [2, 3, 2]


def test_max_nonfinite_holds_for_the_whole_run_across_resumes(tmp_path) -> None:
    run_dir = tmp_path / "run"
    with pytest.raises(SimulatorError, match="3 times"):
        Trainer(validate({**TINY, "max_nonfinite": 2}), run_dir).run()
    # the resumed process meets 4 more (one each 40 of its 180 steps): the run's fifth stops it
    with pytest.raises(SimulatorError, match=r"5 times \(last: .* at step 200\)"):
        resume(run_dir, ["max_nonfinite=4"])


def poison_after_first_evaluation(config: dict, run_dir, network: str) -> Trainer:
    """A trainer whose `network` turns NaN right after its first checkpoint, as a diverging update would."""
    holder: dict[str, Trainer] = {}

    def poison(step: int, evaluation) -> None:
        with torch.no_grad():
            for parameter in getattr(holder["trainer"].agent, network).parameters():
                parameter.fill_(float("nan"))

    holder["trainer"] = Trainer(validate({**config, "eval_interval": 1, "checkpoint_interval": 1}), run_dir, poison)
    return holder["trainer"]


@pytest.mark.parametrize("network", ["actor", "critic"])
def test_a_diverged_agent_is_never_saved(tmp_path, network) -> None:
    trainer = poison_after_first_evaluation({**TINY, "env": "Pendulum-v1"}, tmp_path / "run", network)
    with pytest.raises(DivergedError, match=r"diverged at step .*latest.pt\) is kept; .*lower learning rates"):
        trainer.run()
    kept = checkpoint.load(tmp_path / "run", needs=checkpoint.TRAINING_KEYS)
    assert kept["step"] == 100  # the checkpoint written before the weights broke
    assert all(torch.isfinite(t).all() for t in kept["agent"]["actor"].values())
    assert all(torch.isfinite(t).all() for t in kept["agent"]["critic"].values())


def test_an_abandoned_episode_ends_in_the_memory(tmp_path) -> None:
    # n-step returns must stop where a transition's successor in memory is not its next step
    trainer = Trainer(validate({**TINY, "max_nonfinite": 100, "n_step": 3}), tmp_path / "run")
    trainer.run()
    memory, stored = trainer.memory, len(trainer.memory)
    boundaries = ~np.all(memory.next_obs[:stored - 1] == memory.obs[1:stored], axis=1)
    flagged = (memory.terminated[:stored - 1] + memory.truncated[:stored - 1]) > 0
    assert boundaries.sum() == 7 + 1  # seven abandoned episodes, the reset after step 100 (200 was a drop)
    np.testing.assert_array_equal(flagged, boundaries)


def test_evaluating_a_diverged_checkpoint_is_refused(tmp_path, capsys) -> None:
    run_dir = Trainer(validate({**TINY, "env": "Pendulum-v1", "epochs": 1}), tmp_path / "run").run().run_dir
    saved = checkpoint.load(run_dir)
    next(iter(saved["agent"]["actor"].values())).fill_(float("inf"))
    checkpoint.save({k: v for k, v in saved.items() if k != "format"}, run_dir / "checkpoints" / "latest.pt")
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", "1"]) == EXIT_USER_ERROR
    assert "holds NaN/inf in actor." in capsys.readouterr().err
    assert main(["export", str(run_dir), "--checkpoint", "latest", "--out", str(tmp_path / "p.pt")]) == EXIT_USER_ERROR
    assert "holds NaN/inf in actor." in capsys.readouterr().err and not (tmp_path / "p.pt").exists()
    with pytest.raises(CheckpointError, match=r"holds NaN/inf in actor.* set weights_path to an earlier checkpoint"):
        Trainer(validate({**TINY, "env": "Pendulum-v1", "load_weights": True, "weights_path": str(run_dir)}),
                tmp_path / "warm-start")


def test_a_checkpoint_of_a_diverged_agent_is_refused_and_the_old_one_kept(tmp_path) -> None:
    trainer = Trainer(validate({**TINY, "env": "Pendulum-v1", "epochs": 1}), tmp_path / "run")
    trainer.run()
    latest = tmp_path / "run" / "checkpoints" / "latest.pt"
    before = latest.read_bytes()
    with torch.no_grad():
        next(trainer.agent.critic_target.parameters()).fill_(float("nan"))  # acting still works
    with pytest.raises(DivergedError, match=r"non-finite values in critic_target\."):
        trainer.save_checkpoint(checkpoint.LATEST, 1)
    assert latest.read_bytes() == before


def test_a_nonfinite_reset_observation_is_counted_and_the_env_reset_again(tmp_path) -> None:
    # every other reset reports inf; the run resets at each epoch's end (reset: true) and after each bad one
    trainer = Trainer(validate({**TINY, "env": RESET_IDS[2], "max_nonfinite": 100}), tmp_path / "run")
    trainer.run()
    stored = len(trainer.memory)
    assert stored == 300 and np.all(np.isfinite(trainer.memory.obs[:stored]))
    assert trainer.guard.count == 2  # resets 2 and 4, at steps 100 and 200 (none after the last epoch)
    assert read_csv(tmp_path / "run" / "metrics.csv")["rollout/nonfinite"] == [0, 1, 1]  # in the epoch it began


def test_a_simulator_that_never_resets_finite_stops_with_its_name(tmp_path) -> None:
    with pytest.raises(SimulatorError, match=r"InfOnResetPendulum1-v0 returned non-finite values 4 times \(last: "
                       r"observation \(dims \[0\]\) on reset at step 0\)"):
        Trainer(validate({**TINY, "env": RESET_IDS[1], "max_nonfinite": 3}), tmp_path / "run").run()


def test_a_first_reset_that_is_not_finite_is_logged_in_the_first_row(tmp_path) -> None:
    trainer = Trainer(validate({**TINY, "env": RESET_IDS[2], "max_nonfinite": 100, "reset": False, "epochs": 1}),
                      tmp_path / "run")
    trainer.env.env.set_wrapper_attr("resets", 1)  # the wrapper counts resets: the very first one is the bad one
    trainer.run()
    assert read_csv(tmp_path / "run" / "metrics.csv")["rollout/nonfinite"] == [1]


def test_an_evaluation_episode_that_is_not_finite_stops_with_the_simulator_named(tmp_path) -> None:
    from arise.envs.registry import make_env
    from arise.training.evaluation import evaluate
    from arise.training.policy import load_agent

    run_dir = Trainer(validate({**TINY, "env": "Pendulum-v1", "epochs": 1}), tmp_path / "run").run().run_dir
    _, agent = load_agent(run_dir)
    env = make_env(RESET_IDS[1])
    try:
        with pytest.raises(SimulatorError, match=r"InfOnResetPendulum1-v0 returned a non-finite observation "
                                                 r"\(dims \[0\]\) on reset of the evaluation episode with seed 10000"):
            evaluate(agent, env, 1, seed=0)
    finally:
        env.close()


def test_a_fault_in_the_held_out_episodes_leaves_the_evaluation_to_choose_best_pt(tmp_path, capsys) -> None:
    config = validate({**TINY, "env": HELD_OUT_FAULT_ID, "seed": 0, "eval_interval": 1, "best_check_episodes": 2})
    result = Trainer(config, tmp_path / "run").run()
    metrics = read_csv(tmp_path / "run" / "metrics.csv")
    returns = metrics["eval/mean_return"]
    assert len(result.evaluations) == 3 and not np.isnan(returns).any()  # every evaluation kept and logged
    assert np.isnan(metrics["eval/held_out_return"]).all()
    assert capsys.readouterr().out.count("the held-out episodes at step") >= 1
    best_step = int(metrics["step"][int(np.argmax(returns))])
    assert checkpoint.load(tmp_path / "run", "best.pt", needs=("step",))["step"] == best_step


def test_a_stop_at_an_epoch_end_reset_keeps_that_epoch_row_and_resumes_with_the_next(tmp_path) -> None:
    run_dir = tmp_path / "run"  # the second reset, after epoch 0's row and checkpoint, is the bad one
    with pytest.raises(SimulatorError, match="on reset at step 100"):
        Trainer(validate({**TINY, "env": RESET_IDS[2], "max_nonfinite": 0}), run_dir).run()
    assert read_csv(run_dir / "metrics.csv")["step"] == [100]
    resume(run_dir, ["max_nonfinite=10"])
    metrics = read_csv(run_dir / "metrics.csv")
    assert metrics["step"] == [100, 200, 300] and all(rate > 0 for rate in metrics["time/sps"])
    assert not np.isnan(metrics["train/critic_loss"][0])  # epoch 0's row, whole, kept


def test_the_random_benchmark_and_exploration_stop_at_a_non_finite_step_with_one_line(tmp_path, capsys) -> None:
    for command in ("random", "explore"):  # every 40th step of this Pendulum is NaN or inf, in its first episode
        assert main([command, FAULTY_ID, "--episodes", "1", "--out", str(tmp_path / command)]) == EXIT_USER_ERROR
        err = capsys.readouterr().err
        assert f"{FAULTY_ID} returned a non-finite observation (dims [1]) at step 40 of the random episode" in err
        assert err.count("\n") == 1
        assert not (tmp_path / command / "random.json").exists()  # no averages of NaN written


def test_a_recording_stops_at_a_non_finite_step_and_writes_no_video(tmp_path) -> None:
    from arise.training.video import record_episode

    run_dir = Trainer(validate({**TINY, "env": "Pendulum-v1", "epochs": 1}), tmp_path / "run").run().run_dir
    _, agent = load_agent(run_dir)
    with pytest.raises(SimulatorError, match=f"{FAULTY_ID} returned a non-finite observation \\(dims \\[1\\]\\) "
                                             "at step 40 of the recorded episode with seed 10000"):
        record_episode(agent, FAULTY_ID, tmp_path / "episode.gif", seed=0, size=64)
    assert not (tmp_path / "episode.gif").exists()  # not a video of NaN states


def test_a_stop_at_a_bad_reset_resumes_exactly_after_it(tmp_path) -> None:
    """The resumed run starts with the reset after the bad one (not the bad one again, counted twice),
    and counts that reset's observation in the normaliser, as the run that never stopped did."""
    values = {**TINY, "env": FAST_RESET_ID, "epochs": 6, "algorithm": "td3", "obs_normalization": True,
              "checkpoint_interval": 1, "save_buffer": True}
    whole = Trainer(validate({**values, "max_nonfinite": 100}), tmp_path / "whole")
    whole.run()
    assert whole.guard.count >= 1  # some reset of the run is bad
    with pytest.raises(SimulatorError, match="on reset"):
        Trainer(validate({**values, "max_nonfinite": 0}), tmp_path / "split").run()
    resume(tmp_path / "split", ["max_nonfinite=100"])
    split = checkpoint.load(tmp_path / "split")
    assert split["progress"]["nonfinite"] == whole.guard.count
    assert split["agent"]["obs_normalizer"]["count"] == whole.agent.stats.count
    for key in ("train/critic_loss", "eval/mean_return", "rollout/nonfinite"):
        assert read_csv(tmp_path / "split" / "metrics.csv")[key] == read_csv(tmp_path / "whole" / "metrics.csv")[key]


RUNAWAY = {"env": "Pendulum-v1", "algorithm": "sac", "epochs": 25, "steps": 20, "warm_up": 100, "batch_size": 16,
           "actor_layers": [8, 8], "critic_layers": [8, 8], "eval_episodes": 1, "eval_interval": 1,
           "checkpoint_interval": 1, "keep_policies": True, "plot": "none", "critic_loss_limit": 4}


def run_with_critics_scaled_at_400(run_dir, **changes) -> Trainer:
    """A SAC run whose critics' weights are multiplied by 30 after the checkpoint at step 400, so that
    their TD errors run away as a diverging update's would (the loss goes up by orders of magnitude)."""
    holder: dict[str, Trainer] = {}

    def scale(step: int, evaluation) -> None:
        if step == 400:
            with torch.no_grad():
                for parameter in holder["trainer"].agent.critic.parameters():
                    parameter.mul_(30.0)

    holder["trainer"] = Trainer(validate({**RUNAWAY, **changes}), run_dir, scale)
    return holder["trainer"]


def test_critics_running_away_stop_the_run_before_its_evaluation_and_checkpoint(tmp_path) -> None:
    trainer = run_with_critics_scaled_at_400(tmp_path / "run")  # 16 epochs with updates by step 400
    stop = (r"diverged at step 420: its critic loss rose to .* times the median .* of the previous 16 epochs "
            r"\(critic_loss_limit 4\); .*latest.pt\) is kept; a resume with its memory repeats")
    with pytest.raises(DivergedError, match=stop):
        trainer.run()
    checkpoints = tmp_path / "run" / "checkpoints"
    assert checkpoint.load(checkpoints / "latest.pt")["step"] == 400  # the checkpoint before the critics broke
    assert checkpoint.load(checkpoints / "best.pt")["step"] <= 400  # not evaluated, so never the best
    kept = {path.name for path in (checkpoints / "policies").iterdir()}
    assert "step-400.pt" in kept and "step-420.pt" not in kept  # no policy file of the diverging agent
    metrics = read_csv(tmp_path / "run" / "metrics.csv")
    losses = metrics["train/critic_loss"]
    assert metrics["step"][-1] == 420 and losses[-1] > 4 * float(np.median(losses[-11:-1]))  # logged, for the record
    assert math.isnan(metrics["eval/mean_return"][-1])
    healthy = Trainer(validate(RUNAWAY), tmp_path / "healthy").run()  # the same run untouched: never stopped
    assert healthy.history[-1]["step"] == 500
    unchecked = run_with_critics_scaled_at_400(tmp_path / "unchecked", critic_loss_limit=0).run()  # off: it goes on
    assert unchecked.history[-1]["step"] == 500


@pytest.mark.parametrize(("save_buffer", "stops"), [(True, True), (False, False)])
def test_a_resume_with_its_memory_keeps_the_critic_loss_window(tmp_path, save_buffer: bool, stops: bool) -> None:
    """Critics broken right at a resume: with the memory the checkpointed window judges the first epoch;
    without it the window starts afresh (blind for 10 epochs, then the broken loss is the norm)."""
    run = tmp_path / "run"
    Trainer(validate({**RUNAWAY, "epochs": 20, "save_buffer": save_buffer}), run).run()
    payload = checkpoint.load(run / "checkpoints" / "latest.pt")
    assert len(payload["progress"]["critic_losses"]) == 16  # the epochs with updates by step 400
    for name, value in payload["agent"]["critic"].items():
        payload["agent"]["critic"][name] = value * 30.0
    resumed = Trainer(validate({**RUNAWAY, "save_buffer": save_buffer}), run, resuming=True)
    if stops:
        with pytest.raises(DivergedError, match=r"at step 420: .* of the previous 16 epochs"):
            resumed.run(resume=payload)
    else:
        assert resumed.run(resume=payload).history[-1]["step"] == 500


def test_a_critic_loss_limit_at_or_below_one_is_refused() -> None:
    from arise.errors import ConfigError

    with pytest.raises(ConfigError, match=r"critic_loss_limit.*0 \(off\) or above 1"):
        validate({**RUNAWAY, "critic_loss_limit": 0.5})


def test_an_infinite_epoch_critic_loss_counts_as_a_runaway_and_a_nan_one_is_passed_over() -> None:
    from arise.training.guards import CRITIC_LOSS_MIN_EPOCHS, CRITIC_LOSS_WINDOW, CriticLossWatch

    check = CriticLossWatch(limit=4.0)
    assert check.runaway(math.inf) is None  # too few epochs yet: blind, and inf not kept
    for _ in range(CRITIC_LOSS_MIN_EPOCHS - 1):
        assert check.runaway(1.0) is None
    assert check.runaway(9.0) is None  # still one epoch short of a window to compare with
    assert "rose to inf" in check.runaway(math.inf)  # 10 epochs: median 1.0
    for _ in range(CRITIC_LOSS_WINDOW):
        assert check.runaway(1.0) is None
    assert check.runaway(math.nan) is None  # an epoch with no finite mean: nothing to compare
    assert len(check.losses) == CRITIC_LOSS_WINDOW and not any(map(math.isnan, check.losses))
    assert check.runaway(3.9) is None  # under 4 x the median 1.0, and it joins the window
    assert check.losses[-1] == 3.9
    assert "4.1 times the median 1 of the previous 50 epochs" in check.runaway(4.1)
