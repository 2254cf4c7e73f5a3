"""DDPG's targets computed in the env's child process (remote_targets.py): the run is the same bit for bit as with
them computed here, and no shared file outlives the child's mapping of it."""

import glob
import os

import pytest

import arise.algos.ddpg
from arise import runtime
from arise.config import validate
from arise.fast.remote_targets import SHARED_DIRS, RemoteTargets, shared_bytes, shared_dir
from arise.training.logs import read_csv
from arise.training.loop import Trainer
from arise.training.run import resume, train

from .test_resume import BASE


def shared_files() -> list[str]:
    pattern = f"arise-targets-{os.getpid()}-*"
    return [path for folder in SHARED_DIRS for path in glob.glob(os.path.join(folder, pattern))]


@pytest.mark.parametrize(("batch_norm", "n_step", "precision", "extra", "resumed"),
                         [(False, 1, "fp32", {}, False), (True, 3, "fp32", {"prioritized_replay": True}, False),
                          pytest.param(True, 1, "bf16", {}, True, marks=pytest.mark.slow)])  # a resume too: slow tier
def test_targets_from_the_child_leave_the_run_as_it_is_with_them_computed_here(
        tmp_path, monkeypatch, batch_norm: bool, n_step: int, precision: str, extra: dict, resumed: bool) -> None:
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: True)  # bf16 computes on any CPU, slowly
    values = {**BASE, "env_process": True, "epochs": 4, "actor_batch_norm": batch_norm,
              "critic_batch_norm": batch_norm, "n_step": n_step, "precision": precision, **extra}
    taken = []
    take = RemoteTargets.take
    monkeypatch.setattr(RemoteTargets, "take", lambda self: taken.append(self) or take(self))
    if resumed:  # the checkpoint's weights and statistics loaded into the shared target networks
        train(validate({**values, "epochs": 2}), tmp_path, "child")
        child = resume(tmp_path / "child", ["epochs=4"])
        child_history = read_csv(tmp_path / "child" / "metrics.csv")
    else:
        child = train(validate(values), tmp_path, "child")
        child_history = {key: [row.get(key) for row in child.history] for key in child.history[-1]}
    # every update's but each epoch's last (run after its steps, with no step to hide behind) came from the child
    updates = values["epochs"] * values["steps"] - values["warm_up"] + 1  # from the warm_up-th step on
    epochs_with_updates = values["epochs"] - values["warm_up"] // values["steps"]
    assert len(taken) == updates - epochs_with_updates
    monkeypatch.setattr(arise.algos.ddpg, "remote_targets_for", lambda agent, env, config: None)
    here = train(validate(values), tmp_path, "here")
    here_history = read_csv(tmp_path / "here" / "metrics.csv") if resumed else {
        key: [row.get(key) for row in here.history] for key in here.history[-1]}
    for metric in ("train/critic_loss", "train/actor_loss", "train/q_mean", "eval/mean_return"):
        assert child_history[metric] == here_history[metric], metric


def test_only_ddpg_with_its_env_in_a_child_computes_targets_there_and_its_files_are_gone_once_mapped(tmp_path) -> None:
    built = []
    for name, values in (("child", {"env_process": True}), ("here", {"env_process": False}),
                         ("sac", {"env_process": True, "algorithm": "sac"})):
        trainer = Trainer(validate({**BASE, **values}), tmp_path / name)
        try:
            built.append(getattr(trainer.agent, "remote_targets", None) is not None)  # SAC has none to offload
            assert shared_files() == []  # mapped by both processes, unlinked: nothing to leak if either is killed
        finally:
            trainer.env.close()
    assert built == [True, False, False]


def test_without_room_for_the_shared_tensors_the_update_computes_its_targets_itself(tmp_path, monkeypatch) -> None:
    import arise.fast.remote_targets

    trainer = Trainer(validate({**BASE, "env_process": True}), tmp_path / "room")
    try:
        remote, agent = trainer.agent.remote_targets, trainer.agent
        nets = (agent.actor_target, agent.critic_target)
        placed = [remote.next_obs, remote.rewards, remote.terminated, remote.discounts, remote.targets,
                  *(t for net in nets for t in (*net.parameters(), *net.buffers()))]
        needed = sum(t.numel() * t.element_size() for t in placed)
        assert shared_bytes(agent, BASE["batch_size"]) == needed  # what the room is checked for
    finally:
        trainer.env.close()
    # one 4 kB block free in every folder (~4.6 kB needed): a container's 64 MB /dev/shm that a big network would fill
    monkeypatch.setattr(os, "statvfs", lambda folder: os.statvfs_result((4096, 4096, 100, 1, 1, 0, 0, 0, 0, 255)))
    assert shared_dir(needed) is None and shared_dir(1000) == next(d for d in SHARED_DIRS if os.path.isdir(d))
    monkeypatch.setattr(arise.fast.remote_targets, "shared_dir", lambda needed: None)
    trainer = Trainer(validate({**BASE, "env_process": True}), tmp_path / "no-room")
    try:
        assert trainer.agent.remote_targets is None
    finally:
        trainer.env.close()


def test_a_folder_the_shared_files_cannot_be_made_in_leaves_the_targets_to_this_process(tmp_path, monkeypatch,
                                                                                        capsys) -> None:
    import arise.fast.remote_targets

    monkeypatch.setattr(arise.fast.remote_targets, "shared_dir", lambda needed: str(tmp_path / "gone"))
    values = {**BASE, "env_process": True, "epochs": 2}
    fallen_back = train(validate(values), tmp_path, "fallen-back")
    assert "warning: env_process computes the TD targets in this process (RuntimeError" in capsys.readouterr().out
    monkeypatch.setattr(arise.algos.ddpg, "remote_targets_for", lambda agent, env, config: None)
    here = train(validate(values), tmp_path, "here")
    losses = [[row.get("train/critic_loss") for row in run.history] for run in (fallen_back, here)]
    assert losses[0] == losses[1]


def test_files_of_a_parent_killed_before_its_child_mapped_them_are_removed(tmp_path) -> None:
    import subprocess
    import sys

    from arise.fast.remote_targets import FILE_PREFIX, remove_orphans

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    orphan = tmp_path / f"{FILE_PREFIX}-{gone.stdout.strip()}-ab12-0"
    ours = tmp_path / f"{FILE_PREFIX}-{os.getpid()}-cd34-0"
    orphan.write_bytes(b"0" * 8)
    ours.write_bytes(b"0" * 8)
    remove_orphans(str(tmp_path))
    assert not orphan.exists() and ours.exists()
