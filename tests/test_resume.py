"""train(N) + save + resume + train(N) equals train(2N), bit for bit, on the CPU."""

import json
import math

import pytest
import torch

from arise import runtime
from arise.cli import EXIT_USER_ERROR, main
from arise.config import load, validate
from arise.errors import ConfigError
from arise.training.logs import read_csv
from arise.training.run import resume, train
from tests.resumption import kill_after_first_checkpoint, whole_and_split

BASE = {"env": "pendulum", "steps": 100, "warm_up": 150, "random_warm_up": True, "batch_size": 32,
        "actor_layers": [16, 16], "critic_layers": [16, 16], "noise_type": "ou", "eval_interval": 2,
        "eval_episodes": 1, "checkpoint_interval": 2, "plot": "none", "seed": 11, "save_buffer": True}


@pytest.mark.parametrize(("batch_norm", "n_step", "normalise", "precision"),
                         [(False, 1, False, "fp32"), (True, 1, False, "fp32"), (False, 3, False, "fp32"),
                          (False, 1, True, "fp32"), (True, 1, False, "bf16")])
def test_resumed_run_equals_uninterrupted_run(tmp_path, monkeypatch, batch_norm: bool, n_step: int, normalise: bool,
                                              precision: str) -> None:
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: True)  # bf16 computes on any CPU, slowly
    values = {**BASE, "actor_batch_norm": batch_norm, "critic_batch_norm": batch_norm, "n_step": n_step,
              "obs_normalization": normalise, "precision": precision}
    whole, resumed, whole_rows, split_rows = whole_and_split(values, tmp_path, epochs=6, split_at=3)

    keys = ("step", "rollout/epoch_reward", "train/critic_loss", "train/actor_loss", "train/q_mean")
    for key in keys:
        assert split_rows[key] == whole_rows[key], key  # the CSV continues seamlessly
    assert [r["train/critic_loss"] for r in resumed.history] == [r["train/critic_loss"] for r in whole.history[3:]]
    assert read_csv(tmp_path / "split" / "episodes.csv") == read_csv(tmp_path / "whole" / "episodes.csv")


def test_resume_rewrites_rows_logged_after_the_checkpoint(tmp_path, capsys) -> None:
    import shutil

    from arise.training import checkpoint
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    directory = tmp_path / "r" / "checkpoints"
    latest, memory = checkpoint.load(directory / "latest.pt"), checkpoint.load(directory / "memory.pt")
    assert "memory" not in latest  # the memory has its own file: latest.pt stays small enough to commit
    assert memory["step"] == latest["memory_step"] == 200 and memory["memory"]["size"] == 200
    shutil.copy(directory / "latest.pt", tmp_path / "epoch2.pt")
    resume(tmp_path / "r", ["epochs=3"])
    shutil.copy(tmp_path / "epoch2.pt", directory / "latest.pt")  # as if killed after epoch 3's memory.pt
    capsys.readouterr()
    resume(tmp_path / "r", ["epochs=4"])
    out = capsys.readouterr().out
    assert "is from step 300, the checkpoint from step 200: not used" in out
    assert "resuming without the replay memory" in out
    assert read_csv(tmp_path / "r" / "metrics.csv")["step"] == [100, 200, 300, 400]
    assert read_csv(tmp_path / "r" / "episodes.csv")["step"] == [100, 200, 300, 400]


def test_a_run_killed_with_sigkill_resumes(tmp_path) -> None:
    saved_epoch = kill_after_first_checkpoint(["ddpg/pendulum", "--runs-dir", str(tmp_path), "--name", "k", "--set",
                                               "plot=none", "--set", "epochs=40", "--set", "checkpoint_interval=2"],
                                              tmp_path / "k", epochs=40)
    result = resume(tmp_path / "k", [f"epochs={saved_epoch + 2}"])
    steps = read_csv(tmp_path / "k" / "metrics.csv")["step"]
    assert steps == [200 * (i + 1) for i in range(saved_epoch + 2)]  # no gap, no duplicate
    assert result.history[-1]["step"] == 200 * (saved_epoch + 2)


def test_resume_refuses_to_change_what_is_learnt(tmp_path, capsys) -> None:
    train(validate({**BASE, "epochs": 1}), tmp_path, "r")
    code = main(["train", "--resume", str(tmp_path / "r"), "--set", "tau=0.5"])
    assert code == EXIT_USER_ERROR
    assert "--resume cannot change tau" in capsys.readouterr().err
    config = tmp_path / "r" / "config.json"
    config.write_text(json.dumps({**json.loads(config.read_text()), "tau": 0.5}))  # an edit, no --set
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2"]) == EXIT_USER_ERROR
    assert "config.json gives tau other than its checkpoint was trained with: the file was edited" in (
        capsys.readouterr().err)
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "gamma=0.5"]) == EXIT_USER_ERROR
    assert "config.json gives tau other than" in capsys.readouterr().err  # the edit named, not the override


def test_resume_without_the_memory_refills_it_before_updating(tmp_path) -> None:
    values = {**BASE, "save_buffer": False, "warm_up": 250}
    train(validate({**values, "epochs": 3}), tmp_path, "r")
    resumed = resume(tmp_path / "r", ["epochs=7"])
    assert "train/critic_loss" not in resumed.history[1]  # 200 transitions < warm_up: still refilling
    assert "train/critic_loss" in resumed.history[2]


def test_a_corrupt_memory_file_costs_the_memory_not_the_run(tmp_path, capsys) -> None:
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    (tmp_path / "r" / "checkpoints" / "memory.pt").write_bytes(b"not a checkpoint")
    capsys.readouterr()
    result = resume(tmp_path / "r", ["epochs=4"])
    out = capsys.readouterr().out
    assert "memory.pt' is unreadable: not used" in out and "resuming without the replay memory" in out
    assert result.history[-1]["step"] == 400


def test_turning_save_buffer_off_removes_the_memory_file(tmp_path) -> None:
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    memory = tmp_path / "r" / "checkpoints" / "memory.pt"
    assert memory.is_file()
    resume(tmp_path / "r", ["epochs=4", "save_buffer=false"])
    assert not memory.exists()  # it would never be used again: latest.pt no longer names it


def test_a_resume_inside_an_episode_ends_it_in_the_memory(tmp_path) -> None:
    import numpy as np

    from arise.training import checkpoint
    from arise.training.loop import Trainer

    values = {**BASE, "reset": False, "n_step": 3, "epochs": 1}  # Pendulum's episodes: 200 steps
    train(validate(values), tmp_path, "r")
    trainer = Trainer(validate({**values, "epochs": 2}), tmp_path / "r")
    trainer.run(checkpoint.load(tmp_path / "r" / "checkpoints" / "latest.pt"))
    memory = trainer.memory
    assert memory.truncated[99] == 1 and memory.terminated[99] == 0  # the checkpoint's episode starts again
    assert memory.gather(np.array([98])).discounts.tolist() == pytest.approx([0.99 ** 2])


def test_resume_refuses_to_train_no_further_and_leaves_the_run_alone(tmp_path, capsys) -> None:
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    config_before = (tmp_path / "r" / "config.json").read_text()
    for epochs in ("epochs=1", "epochs=2"):
        assert main(["train", "--resume", str(tmp_path / "r"), "--set", epochs]) == EXIT_USER_ERROR
        assert "has trained 2 epochs" in capsys.readouterr().err
    assert (tmp_path / "r" / "config.json").read_text() == config_before


def test_a_run_logged_before_a_column_existed_gets_it_on_resume(tmp_path) -> None:
    """Runs outlive code versions: a metrics.csv without eval/falls is widened, never misaligned."""
    import csv

    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    path = tmp_path / "r" / "metrics.csv"
    rows = list(csv.reader(path.open()))
    before = read_csv(path)
    dropped = rows[0].index("train/q_mean")  # an older layout, without a column in the middle
    path.write_text("".join(",".join(row[:dropped] + row[dropped + 1:]) + "\n" for row in rows))
    resume(tmp_path / "r", ["epochs=4"])
    header = next(csv.reader(path.open()))
    assert header == [name for name in rows[0] if name != "train/q_mean"] + ["train/q_mean"]
    metrics = read_csv(path)
    assert metrics["step"] == [100, 200, 300, 400]
    assert metrics["eval/mean_return"][1] == before["eval/mean_return"][1]  # earlier rows unchanged
    q_values = metrics["train/q_mean"]
    assert all(math.isnan(q) for q in q_values[:2]) and all(math.isfinite(q) for q in q_values[2:])
    assert metrics["eval/mean_length"][3] == 200 and metrics["eval/falls"][3] == 0  # Pendulum never falls


def test_a_metrics_row_cut_short_by_a_kill_is_dropped_on_resume(tmp_path) -> None:
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    with (tmp_path / "r" / "metrics.csv").open("a") as handle:
        handle.write("2,3")  # the next epoch's row cut inside its step cell (300) when the process died
    resume(tmp_path / "r", ["epochs=3"])
    assert read_csv(tmp_path / "r" / "metrics.csv")["step"] == [100, 200, 300]


def test_resume_names_what_is_wrong_with_the_directory_or_its_checkpoint(tmp_path, capsys) -> None:
    assert main(["train", "--resume", str(tmp_path / "nowhere")]) == EXIT_USER_ERROR
    assert "nowhere' not found: give a run directory" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path)]) == EXIT_USER_ERROR
    assert "is not a run directory (it has no config.json)" in capsys.readouterr().err
    train(validate({**BASE, "epochs": 1}), tmp_path, "r")
    latest = (tmp_path / "r" / "checkpoints" / "latest.pt").read_bytes()
    (tmp_path / "r" / "checkpoints" / "latest.pt").write_bytes(b"")
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2"]) == EXIT_USER_ERROR
    assert "is corrupt or not an arise checkpoint (an empty file)" in capsys.readouterr().err
    (tmp_path / "r" / "checkpoints" / "latest.pt").unlink()
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2"]) == EXIT_USER_ERROR
    assert "has no checkpoints/latest.pt (no checkpoint written yet, or it was moved); to go on from its best.pt, " \
           "copy it to latest.pt" in capsys.readouterr().err
    (tmp_path / "r" / "checkpoints" / "latest.pt").write_bytes(latest)
    policy = tmp_path / "policy.pt"
    assert main(["export", str(tmp_path / "r"), "--out", str(policy)]) == 0
    (tmp_path / "r" / "checkpoints" / "latest.pt").write_bytes(policy.read_bytes())
    capsys.readouterr()
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2"]) == EXIT_USER_ERROR
    assert "has no epoch, step, episodes, progress, rng: it is a policy file" in capsys.readouterr().err


def test_resume_spots_a_checkpoint_of_another_run(tmp_path, capsys) -> None:
    train(validate({**BASE, "epochs": 1}), tmp_path, "r")
    config = tmp_path / "r" / "config.json"
    config.write_text(config.read_text().replace('"env": "pendulum"', '"env": "inverted-pendulum"'))
    for also in ([], ["--set", "tau=0.5"]):  # an unrelated override changes nothing in that diagnosis
        assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2", *also]) == EXIT_USER_ERROR
        assert "was trained with another env or algorithm than its config.json says" in capsys.readouterr().err


def test_a_run_started_from_weights_resumes_after_their_file_is_gone(tmp_path) -> None:
    import shutil

    train(validate({**BASE, "epochs": 1}), tmp_path, "source")
    source = tmp_path / "source" / "checkpoints" / "latest.pt"
    warm = {**BASE, "epochs": 1, "load_weights": True, "weights_path": str(source)}
    train(validate(warm), tmp_path, "warm")
    shutil.rmtree(tmp_path / "source")
    resumed = resume(tmp_path / "warm", ["epochs=2"])  # its own checkpoint holds the weights
    assert resumed.history[-1]["step"] == 2 * BASE["steps"]


def test_a_checkpoint_without_a_whole_epoch_count_is_refused(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    train(validate({**BASE, "epochs": 1}), tmp_path, "r")
    latest = tmp_path / "r" / "checkpoints" / "latest.pt"
    saved = checkpoint.load(latest)
    checkpoint.save({**{k: v for k, v in saved.items() if k != "format"}, "epoch": "one"}, latest)
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=2"]) == EXIT_USER_ERROR
    assert "has no whole epoch count (got 'one')" in capsys.readouterr().err


@pytest.mark.parametrize("damage", [{"rng": {}}, {"rng": {"torch": "x"}}, {"progress": {}}, {"progress": "x"},
                                    {"progress": "best_eval"}, {"progress": "best_scored_on"}, {"step": "abc"},
                                    {"step": -1}, {"config": "x"}])
def test_a_checkpoint_with_malformed_counters_is_refused_before_a_file_changes(tmp_path, capsys, damage) -> None:
    from arise.training import checkpoint
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    latest = tmp_path / "r" / "checkpoints" / "latest.pt"
    saved = {k: v for k, v in checkpoint.load(latest).items() if k != "format"}
    if damage == {"progress": "best_eval"}:  # a checkpoint that trained a whole epoch, then failed to compare
        damage = {"progress": {**saved["progress"], "best_eval": "x"}}
    if damage == {"progress": "best_scored_on"}:  # one count where two belong
        damage = {"progress": {**saved["progress"], "best_scored_on": [1]}}
    checkpoint.save({**saved, **damage}, latest)
    before = files_of(tmp_path / "r")
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=3"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "damaged" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert files_of(tmp_path / "r") == before  # the logs' rows are all kept


def files_of(run_dir) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in (run_dir / "config.json", run_dir / "metrics.csv",
                                                      run_dir / "episodes.csv", run_dir / "checkpoints" / "latest.pt")}


def test_a_second_trainer_of_a_run_in_progress_is_refused(tmp_path, capsys) -> None:
    import fcntl
    import os

    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    before = files_of(tmp_path / "r")
    fd = os.open(tmp_path / "r" / ".lock", os.O_RDWR)  # what a training process holds
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=4"]) == EXIT_USER_ERROR
        assert "is being trained by another process now" in capsys.readouterr().err
    finally:
        os.close(fd)
    assert files_of(tmp_path / "r") == before
    assert resume(tmp_path / "r", ["epochs=3"]).history[-1]["step"] == 300  # free again once it ends


def test_a_resume_that_fails_on_a_damaged_log_changes_no_file(tmp_path, capsys) -> None:
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    with (tmp_path / "r" / "metrics.csv").open("a") as handle:  # rows after the checkpoint, to be cut on resume
        handle.write(",".join(["3", "300"] + [""] * 20) + "\n")
    episodes = tmp_path / "r" / "episodes.csv"
    header, rows = episodes.read_bytes().split(b"\n", 1)
    first = rows.split(b"\n", 1)[0].split(b",")
    unstepped = [b",".join([first[0], step, *first[2:]]) + b"\n" for step in (b"", b"nan")]  # else cut, as later
    for damage in (b"1,2\n", b"\xff\xfe,1\n", *unstepped):  # a row of the wrong length; bytes not UTF-8
        episodes.write_bytes(header + b"\n" + damage + rows)
        before = files_of(tmp_path / "r")
        assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=7"]) == EXIT_USER_ERROR
        err = capsys.readouterr().err
        assert "episodes.csv" in err and "damaged" in err and "Traceback" not in err
        assert files_of(tmp_path / "r") == before


def test_a_resume_from_a_checkpoint_holding_nan_is_refused_before_training(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    latest = tmp_path / "r" / "checkpoints" / "latest.pt"
    saved = checkpoint.load(latest)
    next(iter(saved["agent"]["actor"].values())).fill_(float("inf"))
    checkpoint.save({k: v for k, v in saved.items() if k != "format"}, latest)
    before = files_of(tmp_path / "r")
    assert main(["train", "--resume", str(tmp_path / "r"), "--set", "epochs=4"]) == EXIT_USER_ERROR
    assert "holds NaN/inf in actor." in capsys.readouterr().err
    assert files_of(tmp_path / "r") == before


def test_a_memory_file_that_does_not_fit_costs_the_memory_not_the_run(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    from arise.training.loop import Trainer

    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    path = tmp_path / "r" / "checkpoints" / "memory.pt"
    saved = checkpoint.load(path)
    del saved["memory"]["rng"]  # read last: every array is in place when loading it fails
    checkpoint.save({k: v for k, v in saved.items() if k != "format"}, path)
    capsys.readouterr()
    trainer = Trainer(validate({**BASE, "epochs": 4}), tmp_path / "r")
    trainer.run(checkpoint.load(tmp_path / "r", needs=checkpoint.TRAINING_KEYS))
    out = capsys.readouterr().out
    assert "does not fit this run ('rng'): not used" in out and "resuming without the replay memory" in out
    assert trainer.step == 400 and len(trainer.memory) == 200  # only what the resume gathered, none half-loaded


def test_a_new_run_rechecks_its_directory_once_it_holds_the_lock(tmp_path, monkeypatch) -> None:
    from arise.errors import ConfigError
    from arise.training import loop as train_module

    built = train_module.Trainer.__init__

    def another_process_begins_meanwhile(self, config, run_dir, on_evaluation=None) -> None:
        built(self, config, run_dir, on_evaluation)
        run_dir.mkdir(parents=True)
        (run_dir / "metrics.csv").write_text("epoch,step\n0,100\n")  # between the first check and the lock

    monkeypatch.setattr(train_module.Trainer, "__init__", another_process_begins_meanwhile)
    with pytest.raises(ConfigError, match="already exists and is not empty"):
        train(validate({**BASE, "epochs": 1}), tmp_path, "r")
    assert (tmp_path / "r" / "metrics.csv").read_text() == "epoch,step\n0,100\n"


def test_a_memory_file_too_big_for_this_machine_stops_the_resume_with_the_fix(tmp_path, monkeypatch) -> None:
    from arise.errors import CheckpointError
    from arise.training import checkpoint

    train(validate({**BASE, "epochs": 2}), tmp_path, "r")
    metrics = (tmp_path / "r" / "metrics.csv").read_bytes()
    real_load = torch.load

    def out_of_memory_on_the_memory(file, *args, **kwargs):  # what torch's CPU allocator raises
        if str(file).endswith(checkpoint.MEMORY):
            raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: can't allocate memory: "
                               "you tried to allocate 431000000 bytes. Error code 12 (Cannot allocate memory)")
        return real_load(file, *args, **kwargs)

    monkeypatch.setattr(torch, "load", out_of_memory_on_the_memory)
    with pytest.raises(CheckpointError, match=r"memory.pt' \(0\.\d\d GB\) does not fit in this machine's free "
                       "memory: free some and resume again, or move the file away"):
        resume(tmp_path / "r", ["epochs=4"])
    assert (tmp_path / "r" / "metrics.csv").read_bytes() == metrics  # nothing of the run changed
    assert (tmp_path / "r" / "checkpoints" / "memory.pt").is_file()


def test_a_resume_may_lower_the_learning_rates_from_its_first_epoch_on(tmp_path) -> None:
    import shutil

    values = {**BASE, "algorithm": "sac", "epochs": 3, "checkpoint_interval": 3, "actor_learning_rate": 3e-4,
              "critic_learning_rate": 3e-4}
    train(validate(values), tmp_path, "plain")
    shutil.copytree(tmp_path / "plain", tmp_path / "settled")
    plain = resume(tmp_path / "plain", ["epochs=6"])
    settled = resume(tmp_path / "settled", ["epochs=6", "actor_learning_rate=1e-4", "lr_decay_milestones=[5]"])
    assert [r["train/actor_lr"] for r in plain.history] == [3e-4] * 3
    assert [r["train/actor_lr"] for r in settled.history] == pytest.approx([1e-4, 1e-4, 5e-5])
    assert [r["train/critic_lr"] for r in settled.history] == pytest.approx([3e-4, 3e-4, 1.5e-4])
    assert [r["train/actor_loss"] for r in settled.history] != [r["train/actor_loss"] for r in plain.history]
    assert json.loads((tmp_path / "settled" / "config.json").read_text())["actor_learning_rate"] == 1e-4


def _as_written_by_an_older_arise(run_dir, extra: dict, agent_extra: dict | None = None) -> None:
    """config.json and latest.pt as an arise that still had the retired keys wrote them."""
    from arise.training import checkpoint

    config = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(json.dumps({**config, **extra}))
    latest = run_dir / "checkpoints" / "latest.pt"
    payload = checkpoint.load(latest)
    payload["config"] = {**payload["config"], **extra}
    payload["agent"] = {**payload["agent"], **(agent_extra or {})}
    checkpoint.save({k: v for k, v in payload.items() if k != "format"}, latest)


def test_an_older_run_directory_resumes_or_says_in_one_line_what_changed(tmp_path, capsys) -> None:
    import shutil

    from arise.training.policy import load_agent

    values = {**BASE, "algorithm": "sac", "epochs": 3, "checkpoint_interval": 3}
    train(validate(values), tmp_path, "old")
    for name in ("off", "on", "mid-pull"):
        shutil.copytree(tmp_path / "old", tmp_path / name)
    # the retired keys at their old defaults: the memory-less resume's remedies never acted in a run with its memory
    _as_written_by_an_older_arise(tmp_path / "off", {"resume_anchor": 10.0, "resume_anchor_tau": 1e-4,
                                                     "resume_anchor_updates": None, "resume_conservatism": 1.0,
                                                     "critic_conservatism": 0.0, "training_episode_limit": 0,
                                                     "clip_range_vf": None, "resume_refill": 10_000})
    assert load_agent(tmp_path / "off")[0].algorithm == "sac"  # its policies still load
    assert load(tmp_path / "off" / "config.json").algorithm == "sac"  # and its config.json trains a new run
    assert resume(tmp_path / "off", ["epochs=4"]).history[-1]["step"] == 400
    _as_written_by_an_older_arise(tmp_path / "on", {"critic_conservatism": 1.0})
    assert main(["train", "--resume", str(tmp_path / "on"), "--set", "epochs=4"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "trained with critic_conservatism=1.0, which arise no longer " \
        "has" in err and "start a new run" in err
    assert load_agent(tmp_path / "on")[0].algorithm == "sac"
    with pytest.raises(ConfigError, match=r"sets critic_conservatism=1.0, which arise no longer has: remove that key"):
        load(tmp_path / "on" / "config.json")
    _as_written_by_an_older_arise(tmp_path / "mid-pull", {}, {"anchor_updates_left": 12})
    assert main(["train", "--resume", str(tmp_path / "mid-pull"), "--set", "epochs=4"]) == EXIT_USER_ERROR
    assert "held the policy near a trailing copy of itself (resume_anchor)" in capsys.readouterr().err


def test_a_resume_keeps_the_torch_threads_its_run_chose_and_says_so(tmp_path, capsys, monkeypatch) -> None:
    from arise.runtime import ThreadChoice

    chosen = []

    def choose(requested: int = 0, reserved: int = 0) -> ThreadChoice:
        chosen.append(requested)
        return ThreadChoice(requested or 2, "auto: for the test")

    monkeypatch.setattr(runtime, "torch_threads", choose)
    train(validate({**BASE, "epochs": 2, "threads": 0}), tmp_path, "r")
    assert "torch threads: 2 (auto: for the test)" in capsys.readouterr().out
    assert main(["status", str(tmp_path / "r")]) == 0
    assert "torch threads 2 (a resume keeps them)" in capsys.readouterr().out
    resume(tmp_path / "r", ["epochs=3"])  # the machine's load may have changed: the run's arithmetic may not
    assert chosen[-1] == 2 and "torch threads: 2 (as the run began with them" in capsys.readouterr().out
    resume(tmp_path / "r", ["epochs=4", "threads=1"])  # an explicit count wins
    assert chosen[-1] == 1
