"""What a Python user needs, in one import (`from arise import api`):

    from arise import api
    config = api.load_config("sac/humanoid-mujoco", ["seed=1", "epochs=50"])  # a preset or a params.json
    result = api.train(config, runs_root="runs", name="my-run")  # .run_dir, .history, .evaluations
    result = api.resume("runs/my-run", ["epochs=100"])  # continue it exactly
    config, agent = api.load_agent("runs/my-run")  # a run directory, checkpoint or policy file
    env = api.make_env(config.env)
    print(api.evaluate(agent, env, episodes=10, seed=0).summary())
    action = agent.act(env.reset(seed=0)[0], explore=False)  # in [-1, 1]; the env wrapper rescales it

Errors a user can fix are `api.AriseError`s with a one-line message.
"""

from arise.config import RunConfig
from arise.config import load as load_config
from arise.envs.registry import make_env
from arise.errors import AriseError
from arise.training.evaluation import Evaluation, evaluate
from arise.training.frame import TrainResult
from arise.training.policy import export as export_policy
from arise.training.policy import load_agent
from arise.training.policy import shipped as shipped_policy
from arise.training.run import resume, train

__all__ = ["AriseError", "Evaluation", "RunConfig", "TrainResult", "evaluate", "export_policy", "load_agent",
           "load_config", "make_env", "resume", "shipped_policy", "train"]
