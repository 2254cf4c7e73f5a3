"""The training env in a child process (env_process): the same simulator, steps and body readings as in
this process, resumable bit for bit, and a clear stop when the child dies."""

import os
import signal
import threading
from multiprocessing.connection import Pipe

import numpy as np
import pytest

from arise.config import validate
from arise.errors import EnvError, SimulatorError
from arise.fast.env_process import EnvProcess, InProcessEnv, _send_error, _unpickled
from arise.training.logs import read_csv
from arise.training.loop import Trainer
from arise.training.run import resume, train

from .test_resume import BASE


@pytest.mark.parametrize("name", ["humanoid", "inverted-pendulum"])  # PyBullet's probe reads the robot, MuJoCo's info
def test_a_child_process_steps_and_reads_the_body_as_this_process_does(name: str) -> None:
    child, here = EnvProcess(name), InProcessEnv(name)
    try:
        assert child.observation_space == here.observation_space and child.action_space == here.action_space
        np.testing.assert_array_equal(child.reset(seed=5), here.reset(seed=5))
        here_pose = here.probe.pose()
        assert child.probe.pose() == here_pose and child.probe.dt == here.probe.dt
        actions = np.random.default_rng(0).uniform(-1, 1, (150, *here.action_space.shape)).astype(np.float32)
        resets = 0
        for i, action in enumerate(actions):
            action = action.astype(np.float64) if i % 3 == 0 else action  # not float32: sent as a pickle
            child.step_async(action)
            here.step_async(action)
            (child_obs, *child_rest), (here_obs, *here_rest) = child.step_wait(), here.step_wait()
            np.testing.assert_array_equal(child_obs, here_obs)
            assert child_obs.dtype == here_obs.dtype
            assert child_rest[:3] == here_rest[:3]  # reward, terminated, truncated
            assert child.probe.pose() == here.probe.pose()
            assert child.probe.components({}) == here.probe.components(here_rest[3])
            if here_rest[1] or here_rest[2]:  # the child has reset already: the same generator state, the same reset
                state = here.rng_state
                assert child.rng_state == state
                np.testing.assert_array_equal(child.reset(), here.reset())
                assert child.probe.pose() == here.probe.pose()
                resets += 1
        for action in actions:  # to an episode's end, then a seeded reset: done anew, not the child's reset
            child.step_async(action)
            here.step_async(action)
            child.step_wait()
            if any(here.step_wait()[2:4]):
                break
        else:
            raise AssertionError("no episode ended: the seeded reset below would not follow the child's own")
        np.testing.assert_array_equal(child.reset(seed=9), here.reset(seed=9))
        assert child.probe.pose() == here.probe.pose()
        child.rng_state = state = here.rng_state  # a resume sets the generator that draws the resets
        np.testing.assert_array_equal(child.reset(), here.reset())
        assert child.rng_state == here.rng_state != state
    finally:
        child.close()
        here.close()
    assert resets or name == "inverted-pendulum"  # random actions fell the humanoid: resets were compared


@pytest.mark.slow  # two child processes and a resume: ~25 s
def test_a_run_stepping_its_env_in_a_child_resumes_bit_for_bit(tmp_path) -> None:
    values = {**BASE, "env_process": True}
    whole = train(validate({**values, "epochs": 6}), tmp_path, "whole")
    train(validate({**values, "epochs": 3, "checkpoint_interval": 3}), tmp_path, "split")
    resumed = resume(tmp_path / "split", ["epochs=6"])
    assert [r["train/critic_loss"] for r in resumed.history] == [r["train/critic_loss"] for r in whole.history[3:]]
    assert read_csv(tmp_path / "split" / "episodes.csv") == read_csv(tmp_path / "whole" / "episodes.csv")
    # its actions come from the policy one update behind: the same run in one process learns otherwise
    here = train(validate({**BASE, "epochs": 6}), tmp_path, "here")
    assert [r["rollout/epoch_reward"] for r in here.history[:1]] == [r["rollout/epoch_reward"]
                                                                     for r in whole.history[:1]]  # random warm-up
    assert here.history[-1]["train/critic_loss"] != whole.history[-1]["train/critic_loss"]


@pytest.mark.slow
def test_a_child_that_dies_stops_the_run_with_its_checkpoint_kept(tmp_path) -> None:
    config = validate({**BASE, "env_process": True, "epochs": 6, "eval_interval": 2, "checkpoint_interval": 2})
    trainer = Trainer(config, tmp_path / "died")
    trainer.on_evaluation = lambda step, result: trainer.env._process.kill()  # as a simulator's crash would
    with pytest.raises(SimulatorError, match=r"the process stepping pendulum died \(exit code -9\); resume the run"):
        trainer.run()
    assert read_csv(tmp_path / "died" / "metrics.csv")["step"] == [100, 200]  # the rows up to the checkpoint
    resumed = resume(tmp_path / "died", ["epochs=4"])
    assert resumed.history[-1]["step"] == 400


def test_a_run_refused_after_its_env_is_built_leaves_no_child_process(tmp_path, monkeypatch) -> None:
    import arise.training.loop
    from arise.errors import ConfigError

    built = []
    monkeypatch.setattr(arise.training.loop, "training_env",
                        lambda name, in_child: built.append(EnvProcess(name)) or built[-1])
    config = validate({**BASE, "env_process": True, "reward_weights": {"progress": 2}})  # Pendulum has no components
    with pytest.raises(ConfigError, match="reward_weights names progress, not a reward component of pendulum"):
        Trainer(config, tmp_path / "refused")
    assert len(built) == 1 and built[0]._process.poll() is not None  # the child was closed, not left running


def test_a_child_that_cannot_build_its_env_raises_the_same_error_here() -> None:
    with pytest.raises(EnvError, match=r"unknown environment 'pendulm'; did you mean 'pendulum'"):
        EnvProcess("pendulm")


def test_ctrl_c_leaves_the_child_to_its_parent() -> None:
    child = EnvProcess("pendulum")  # Ctrl-C signals the whole group: the parent stops the run, then closes it
    try:
        child.reset(seed=0)
        os.kill(child._process.pid, signal.SIGINT)
        child.step_async(np.zeros(1, np.float32))
        assert child.step_wait()[0].shape == (3,)
    finally:
        child.close()
    assert child._process.returncode == 0


class _ErrorHoldingALock(Exception):
    def __init__(self) -> None:
        super().__init__("the simulator's handle is gone")
        self.lock = threading.Lock()  # cannot be pickled


def test_an_error_that_cannot_be_pickled_reaches_the_parent_as_its_text() -> None:
    child_end, parent_end = Pipe()
    _send_error(child_end, _ErrorHoldingALock())
    status, error = _unpickled(parent_end.recv_bytes())
    assert status == "error" and isinstance(error, RuntimeError)
    assert str(error) == "_ErrorHoldingALock: the simulator's handle is gone"
