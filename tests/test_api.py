"""The Python API (`arise.api`), used as its docstring and the README show it."""

import pytest

from arise import api


def test_the_documented_python_api_trains_resumes_loads_and_evaluates(tmp_path) -> None:
    config = api.load_config("ddpg/pendulum", ["epochs=2", "steps=100", "warm_up=50", "eval_interval=1",
                                               "eval_episodes=1", "plot=none", "seed=3"])
    result = api.train(config, runs_root=str(tmp_path), name="my-run")
    assert isinstance(result, api.TrainResult) and result.run_dir == tmp_path / "my-run"
    assert [row["step"] for row in result.history] == [100, 200]
    resumed = api.resume(str(tmp_path / "my-run"), ["epochs=3"])
    assert [row["step"] for row in resumed.history] == [300]
    loaded, agent = api.load_agent(tmp_path / "my-run")
    assert loaded.env == config.env and loaded.epochs == 3
    env = api.make_env(loaded.env)
    try:
        evaluation = api.evaluate(agent, env, episodes=2, seed=0)
        action = agent.act(env.reset(seed=0)[0], explore=False)
    finally:
        env.close()
    assert isinstance(evaluation, api.Evaluation) and "over 2 episodes" in evaluation.summary()
    assert action.shape == (1,) and -1 <= float(action[0]) <= 1
    with pytest.raises(api.AriseError, match="did you mean 'tau'"):
        api.load_config("ddpg/pendulum", ["tua=1"])
