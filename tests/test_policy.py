"""Policy files (the acting part of a checkpoint) and `arise walk` with the shipped policy."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from arise.cli import EXIT_USER_ERROR, main
from arise.config import validate
from arise.training.evaluation import Evaluation
from arise.training.policy import load_agent, shipped
from arise.training.run import train
from tests.test_train import TINY


@pytest.mark.parametrize("algorithm", ["ddpg", "sac", "tqc", "crossq"])
def test_exported_policy_acts_exactly_as_the_checkpoint(tmp_path, algorithm, capsys) -> None:
    run = train(validate({**TINY, "algorithm": algorithm, "obs_normalization": True}), tmp_path, "run").run_dir
    out = tmp_path / "policy.pt"
    assert main(["export", str(run), "--out", str(out), "--checkpoint", "latest"]) == 0
    assert "after 300 env steps" in capsys.readouterr().out
    full = (run / "checkpoints" / "latest.pt").stat().st_size
    assert out.stat().st_size < full / 2  # no critics, targets or optimiser moments
    _, from_checkpoint = load_agent(run, "latest.pt")
    _, from_policy = load_agent(out)
    observations = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32) * 3
    for obs in observations:  # the same deterministic action, normalisation included
        np.testing.assert_array_equal(from_policy.act(obs, explore=False), from_checkpoint.act(obs, explore=False))
    assert main(["evaluate", str(out), "--episodes", "1"]) == 0
    assert main(["export", str(out), "--out", str(tmp_path / "again.pt")]) == EXIT_USER_ERROR
    assert "already a policy file" in capsys.readouterr().err
    assert main(["export", str(run), "--out", str(out), "--checkpoint", "latest"]) == 0  # a newer policy replaces it


def test_checkpoint_choice_with_a_file_is_refused_not_ignored(tmp_path, capsys) -> None:
    run = train(validate(TINY), tmp_path, "run").run_dir
    latest = str(run / "checkpoints" / "latest.pt")
    for command in (["evaluate", latest], ["render", latest, "--out", str(tmp_path / "w.gif")],
                    ["export", latest, "--out", str(tmp_path / "p.pt")]):
        assert main([*command, "--checkpoint", "best"]) == EXIT_USER_ERROR
        assert "--checkpoint picks a checkpoint of a run directory, and" in capsys.readouterr().err
    assert main(["evaluate", latest, "--episodes", "1"]) == 0  # the file itself, as before
    assert main(["render", str(run), "--checkpoint", "best", "--out", str(tmp_path / "W.GIF"), "--max-steps", "5"]) == 0
    assert Image.open(tmp_path / "W.GIF").format == "GIF"  # the suffix in any case


def test_exporting_a_checkpoint_written_before_any_evaluation_says_so(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    run = train(validate(TINY), tmp_path, "run").run_dir
    latest = run / "checkpoints" / "latest.pt"
    saved = {k: v for k, v in checkpoint.load(latest).items() if k != "format"}
    saved["progress"]["best_eval"] = float("-inf")  # as a checkpoint before the first evaluation holds it
    checkpoint.save(saved, latest)
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "p.pt"), "--checkpoint", "latest"]) == 0
    assert "after 300 env steps (not evaluated yet)" in capsys.readouterr().out


def test_export_never_overwrites_a_checkpoint(tmp_path, capsys) -> None:
    run = train(validate(TINY), tmp_path, "run").run_dir
    latest = run / "checkpoints" / "latest.pt"
    before = latest.read_bytes()
    assert main(["export", str(run), "--out", str(latest)]) == EXIT_USER_ERROR
    assert "exists and is not a policy file" in capsys.readouterr().err
    assert latest.read_bytes() == before
    (tmp_path / "folder.pt").mkdir()
    assert main(["export", str(run), "--out", str(tmp_path / "folder.pt")]) == EXIT_USER_ERROR
    assert "is a directory" in capsys.readouterr().err
    assert main(["export", str(run), "--out", str(tmp_path / "policy.json")]) == EXIT_USER_ERROR
    assert "a policy file ends in .pt" in capsys.readouterr().err
    shipped_copy = tmp_path / "humanoid-mujoco.pt"
    shipped_copy.write_bytes(shipped("humanoid-mujoco").read_bytes())
    assert main(["export", str(run), "--out", str(shipped_copy)]) == EXIT_USER_ERROR  # a slip of --out
    assert ("is a policy for crossq on humanoid-mujoco, this one is ddpg on pendulum: it was left as it is"
            in capsys.readouterr().err)
    assert shipped_copy.read_bytes() == shipped("humanoid-mujoco").read_bytes()


def test_export_refuses_a_checkpoint_whose_actor_would_not_act(tmp_path, capsys) -> None:
    from arise.training import checkpoint
    run = train(validate(TINY), tmp_path, "run").run_dir
    saved = checkpoint.load(run)
    del saved["agent"]["actor"]
    checkpoint.save({k: v for k, v in saved.items() if k != "format"}, run / "checkpoints" / "latest.pt")
    capsys.readouterr()
    out = tmp_path / "policy.pt"
    assert main(["export", str(run), "--checkpoint", "latest", "--out", str(out)]) == EXIT_USER_ERROR
    assert "does not fit the networks its own config describes" in capsys.readouterr().err
    assert not out.exists()
    policy = checkpoint.load(shipped("humanoid-mujoco"))  # a policy file without its actor must not act at random
    del policy["agent"]["actor"]
    checkpoint.save({k: v for k, v in policy.items() if k != "format"}, out)
    assert main(["evaluate", str(out), "--episodes", "1"]) == EXIT_USER_ERROR
    assert f"policy file '{out}' has no actor: it is damaged" in capsys.readouterr().err


def test_walk_renders_the_shipped_humanoid(tmp_path, capsys) -> None:
    out = tmp_path / "walk.gif"
    assert main(["walk", "--out", str(out), "--max-steps", "30"]) == 0
    assert str(out) in capsys.readouterr().out
    with Image.open(out) as gif:
        assert gif.n_frames >= 10 and max(gif.size) == 240
        gif.seek(5)
        assert len(gif.convert("RGB").getcolors(4096)) <= 64  # a small palette without dithering keeps GIFs small
    pybullet = tmp_path / "humanoid.gif"  # the report's body, drawn by PyBullet's own renderer
    assert main(["walk", "--body", "humanoid", "--out", str(pybullet), "--max-steps", "30"]) == 0
    assert str(pybullet) in capsys.readouterr().out
    with Image.open(pybullet) as gif:
        assert gif.n_frames >= 10 and max(gif.size) == 240
    assert main(["walk", "--body", "pendulum", "--out", str(out)]) == EXIT_USER_ERROR
    assert "no policy is shipped for 'pendulum'; shipped: humanoid, humanoid-mujoco" in capsys.readouterr().err


def three_evaluation_episodes(policy: Path) -> Evaluation:
    """The policy's first 3 evaluation episodes (`arise evaluate POLICY --episodes 3`), with its body's metrics."""
    from arise.envs.bodies import EpisodeTracker, make_probe
    from arise.envs.registry import make_env
    from arise.training.evaluation import evaluate

    config, agent = load_agent(policy)
    env = make_env(config.env)
    try:
        return evaluate(agent, env, 3, seed=0, tracker=EpisodeTracker(make_probe(env)))
    finally:
        env.close()


def test_shipped_humanoid_policy_walks_upright_where_random_actions_fall() -> None:
    """Random actions fall after ~25 steps on Humanoid-v5; the shipped policy (CrossQ seed 32 at 175k steps) stays
    up the whole 1000-step episode and walks: >= 6000 is the walking threshold, 7,970 ± 5 and 40.4 m on these three,
    its torso 16 degrees from vertical on average (the SAC policy shipped before it walked folded ~60 degrees)."""
    result = three_evaluation_episodes(shipped("humanoid-mujoco"))
    assert result.mean_length == 1000 and result.mean >= 7000
    assert result.mean_metric("distance") >= 35.0
    assert result.mean_metric("torso_tilt_mean_deg") <= 20.0  # upright: within 20 degrees of vertical


def test_shipped_pybullet_humanoid_policy_walks_forward() -> None:
    """The report's body: random actions fall after ~20 steps and travel 0.02 m; the shipped policy
    (past its threshold, >= 2,500 with no falls) walks the 1000 steps ~23 m forward on its evaluation seeds
    (2,746 ± 29, 23.4 m on these three, on a 2-core AMD EPYC). It fell in none of 70 other episodes, but float
    rounding differs between CPUs, so the bounds leave room for one fall in the three."""
    result = three_evaluation_episodes(shipped("humanoid"))
    assert result.mean_length >= 650 and result.mean >= 1600 and result.mean_metric("distance") >= 15.0


def test_the_camera_follows_the_walker() -> None:
    """Gymnasium resets MuJoCo's camera to free on every frame; follow_body keeps it on the torso."""
    import mujoco

    from arise.envs.registry import follow_body, make_env

    env = make_env("humanoid-mujoco", render_mode="rgb_array", render_size=64)
    try:
        env.reset(seed=0)
        env.render()
        data = env.unwrapped.data
        data.qpos[:2] = (5.0, -2.0)  # carry the body 5 m forward and 2 m aside
        mujoco.mj_forward(env.unwrapped.model, data)
        follow_body(env)
        env.render()
        lookat = env.unwrapped.mujoco_renderer.viewer.cam.lookat
        np.testing.assert_allclose(lookat, data.xpos[1])
        assert lookat[0] == pytest.approx(5.0, abs=0.2) and lookat[1] == pytest.approx(-2.0, abs=0.2)
    finally:
        env.close()


def test_cheap_rendering_drops_shadows_and_coarsens_only_the_floor() -> None:
    from arise.envs.registry import cheap_rendering, make_env

    env = make_env("humanoid-mujoco", render_mode="rgb_array", render_size=64)
    try:
        model = env.unwrapped.model
        before = model.mat_texrepeat.copy()
        cheap_rendering(env)
        assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
        floor = before > 1
        assert floor.any() and (~floor).any()
        np.testing.assert_allclose(model.mat_texrepeat[floor], before[floor] / 4)  # 4x larger floor squares
        np.testing.assert_array_equal(model.mat_texrepeat[~floor], before[~floor])  # bodies' materials untouched
    finally:
        env.close()


def test_keep_policies_writes_every_evaluated_policy(tmp_path, capsys) -> None:
    run = train(validate({**TINY, "eval_interval": 1, "keep_policies": True}), tmp_path, "run").run_dir
    kept = sorted((run / "checkpoints" / "policies").iterdir())
    assert [p.name for p in kept] == ["step-100.pt", "step-200.pt", "step-300.pt"]  # one per evaluation
    _, last = load_agent(kept[-1])
    _, latest = load_agent(run, "latest.pt")  # the same weights: both written after the last epoch
    obs = np.array([0.3, -0.2, 0.1], dtype=np.float32)
    np.testing.assert_array_equal(last.act(obs, explore=False), latest.act(obs, explore=False))
    from arise.training.logs import read_csv

    metrics = read_csv(run / "metrics.csv")  # best.pt and the policy kept at its evaluation: one payload, written twice
    best_step = int(metrics["step"][int(np.argmax(metrics["eval/mean_return"]))])
    _, at_best = load_agent(run / "checkpoints" / "policies" / f"step-{best_step}.pt")
    _, best = load_agent(run, "best.pt")
    np.testing.assert_array_equal(at_best.act(obs, explore=False), best.act(obs, explore=False))
    capsys.readouterr()
    assert main(["evaluate", str(kept[1]), "--episodes", "1"]) == 0
    assert "over 1 episodes" in capsys.readouterr().out
    from arise.training.run import resume

    plain = train(validate(TINY), tmp_path, "plain").run_dir
    resume(plain, ["epochs=4", "keep_policies=true"])  # a long run can start keeping them when it resumes
    assert [p.name for p in (plain / "checkpoints" / "policies").iterdir()] == ["step-400.pt"]
