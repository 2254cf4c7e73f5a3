"""PPO and TRPO through the run's machinery: exact resume, a killed run, policy files and the commands that read them,
config errors; and (slow) that each learns a cheap body."""

import json

import numpy as np
import pytest
import torch

from arise.cli import EXIT_USER_ERROR, main
from arise.config import validate
from arise.training import checkpoint
from arise.training.logs import read_csv
from arise.training.policy import load_agent
from arise.training.run import resume, train
from tests.resumption import kill_after_first_checkpoint, whole_and_split

TINY = {"algorithm": "ppo", "env": "pendulum", "steps": 64, "n_envs": 2, "batch_size": 32, "n_epochs": 2,
        "actor_layers": [16, 16], "critic_layers": [16, 16], "eval_interval": 2, "eval_episodes": 1,
        "checkpoint_interval": 2, "plot": "none", "seed": 3, "threads": 1, "actor_learning_rate": 3e-4,
        "critic_learning_rate": 1e-3}


def same_state(a: object, b: object) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_state(a[key], b[key]) for key in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same_state(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


@pytest.mark.parametrize("values", [
    {},  # Pendulum: every checkpoint falls inside episodes (200 steps each), replayed on resume
    {"obs_normalization": True, "normalize_reward": True, "reward_multiply": 0.5},
    {"algorithm": "trpo", "env": "inverted-pendulum", "obs_normalization": True, "normalize_reward": True},
    {"vector_env": "async", "n_envs": 3, "steps": 60},
], ids=["ppo", "ppo-normalised", "trpo-falls", "ppo-async"])
def test_a_resumed_run_equals_the_uninterrupted_one_bit_for_bit(tmp_path, values: dict) -> None:
    config = {**TINY, **values}
    whole, resumed, uninterrupted, split = whole_and_split(config, tmp_path, epochs=6, split_at=3)
    for key in (key for key in uninterrupted if key.startswith(("train/", "rollout/")) or key == "step"):
        assert np.array_equal(split[key], uninterrupted[key], equal_nan=True), key
    evaluated = ~np.isnan(uninterrupted["eval/mean_return"])  # the split run evaluates its last epoch 3 too
    assert np.array_equal(np.array(split["eval/mean_return"])[evaluated],
                          np.array(uninterrupted["eval/mean_return"])[evaluated])
    assert [row["train/value_loss"] for row in resumed.history] == [row["train/value_loss"]
                                                                   for row in whole.history[3:]]
    assert read_csv(tmp_path / "split" / "episodes.csv") == read_csv(tmp_path / "whole" / "episodes.csv")
    ends = (checkpoint.load(tmp_path / run) for run in ("split", "whole"))
    assert same_state(*(end["agent"] for end in ends))  # networks, optimisers, statistics, generator


def test_a_checkpoint_holds_the_statistics_and_each_envs_episode_in_progress(tmp_path) -> None:
    train(validate({**TINY, "epochs": 2, "obs_normalization": True, "normalize_reward": True}), tmp_path, "r")
    saved = checkpoint.load(tmp_path / "r")
    assert saved["agent"]["obs_normalizer"]["count"] == 2 + 128  # the first resets' observations and every step's
    assert len(saved["reward_scaler"]["returns"]) == 2 and saved["reward_scaler"]["stats"]["count"] == 128
    # 64 steps of each env into its first 200-step episode: its seed and the actions since
    assert [(env["seed"], len(env["actions"])) for env in saved["rng"]["envs"]] == [(3, 64), (4, 64)]
    assert saved["progress"]["threads"] == 1 and saved["step"] == 128 and saved["epoch"] == 2


def test_status_says_how_an_on_policy_run_resumes(tmp_path, capsys) -> None:
    train(validate({**TINY, "epochs": 2}), tmp_path, "r")
    capsys.readouterr()
    assert main(["status", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ppo on pendulum") and "128 of 128 steps" in out
    assert "a resume replays each env's episode in progress (no replay memory on-policy)" in out


def test_a_killed_run_resumes_with_no_gap(tmp_path) -> None:
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "epochs": 400, "checkpoint_interval": 2, "eval_interval": 0}))
    saved_epoch = kill_after_first_checkpoint([str(config), "--runs-dir", str(tmp_path), "--name", "k"], tmp_path / "k",
                                              epochs=400)
    resume(tmp_path / "k", [f"epochs={saved_epoch + 2}"])
    assert read_csv(tmp_path / "k" / "metrics.csv")["step"] == [64 * (i + 1) for i in range(saved_epoch + 2)]


@pytest.mark.parametrize("algorithm", ["ppo", "trpo"])
def test_a_policy_file_exports_evaluates_and_renders(tmp_path, capfd, algorithm: str) -> None:
    train(validate({**TINY, "algorithm": algorithm, "env": "inverted-pendulum", "epochs": 2,
                    "obs_normalization": True}), tmp_path, "r")
    policy = tmp_path / "policy.pt"
    assert main(["export", str(tmp_path / "r"), "--out", str(policy)]) == 0
    saved = checkpoint.load(policy)
    assert set(saved["agent"]) == {"actor", "obs_normalizer", "generator"}  # no value net, no optimiser
    _, from_run = load_agent(tmp_path / "r", "best.pt")
    _, from_file = load_agent(policy)
    obs = np.linspace(-0.2, 0.2, 4)
    assert np.array_equal(from_run.act(obs, explore=False), from_file.act(obs, explore=False))
    capfd.readouterr()
    assert main(["evaluate", str(policy), "--episodes", "2"]) == 0
    assert f"{algorithm} on inverted-pendulum: return" in capfd.readouterr().out
    gif = tmp_path / "balance.gif"
    assert main(["render", str(policy), "--out", str(gif), "--max-steps", "20", "--size", "64"]) == 0
    assert gif.stat().st_size > 1000


@pytest.mark.parametrize(("values", "message"), [
    ({"steps": 65}, "steps (65) is an epoch's rollout over all n_envs envs: it must be a multiple of n_envs (2)"),
    ({"batch_size": 1}, "PPO normalises advantages over each minibatch: batch_size must be at least 2"),
    ({"clip_range": 1.5}, "clip_range: Input should be less than 1"),
    ({"n_env": 4}, "unknown key 'n_env'; did you mean 'n_envs'?"),
    ({"algorithm": "trpo", "max_kl": 0}, "max_kl: Input should be greater than 0"),
    ({"vector_env": "threads"}, "vector_env: Input should be 'sync' or 'async'"),
])
def test_bad_on_policy_values_are_refused_in_one_line(tmp_path, capsys, values: dict, message: str) -> None:
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({**TINY, **values}))
    assert main(["train", str(config), "--runs-dir", str(tmp_path / "runs")]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "runs").exists()


def test_an_off_policy_key_in_a_ppo_config_is_named(tmp_path, capsys) -> None:
    train(validate({**TINY, "epochs": 1, "tau": 0.01, "warm_up": 100}), tmp_path, "r")
    assert "note: PPO does not read tau (a DDPG/TD3/SAC/TQC setting), warm_up (a DDPG/TD3/SAC/TQC/CrossQ setting)" in \
        capsys.readouterr().out



@pytest.mark.parametrize("algorithm", ["ppo", "trpo"])
def test_every_body_has_a_preset_from_rl_zoo(algorithm: str) -> None:
    from arise.config import ignored_keys, load, preset_names
    from arise.envs.registry import REGISTRY

    for body in REGISTRY:
        assert f"{algorithm}/{body}" in preset_names()
        config = load(f"{algorithm}/{body}")
        assert config.env == body and config.algorithm == algorithm and not ignored_keys(config)
        assert config.description.startswith(f"rl-baselines3-zoo hyperparams/{algorithm}.yml")


@pytest.mark.slow
@pytest.mark.parametrize(("preset", "epochs", "threshold"), [("ppo/inverted-pendulum", 750, 900),
                                                             ("trpo/inverted-pendulum", 25, 900)])
def test_learns_to_balance_the_inverted_pendulum(tmp_path, preset: str, epochs: int, threshold: float) -> None:
    from arise.config import load

    config = load(preset, [f"epochs={epochs}", "eval_interval=0", "plot=none", "seed=0"])
    result = train(config, tmp_path, "learn")
    assert result.evaluations[-1][1].mean >= threshold
