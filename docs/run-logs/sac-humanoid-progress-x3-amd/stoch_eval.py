# ruff: noqa
import sys, numpy as np
from arise import checkpoint
from arise.evaluate import agent_from_payload, EVAL_SEED_OFFSET
from arise.envs import make_env
path = sys.argv[1]; payload = checkpoint.load(path, sys.argv[2] if len(sys.argv) > 2 else "latest.pt")
cfg, agent = agent_from_payload(payload, path)
env = make_env(cfg.env)
for explore in (True,):
    rets, falls, xs = [], 0, []
    for i in range(10):
        obs, _ = env.reset(seed=cfg.seed + EVAL_SEED_OFFSET + i); total = 0.0
        for t in range(1000):
            obs, r, term, trunc, _ = env.step(agent.act(obs, explore=explore)); total += r
            if term or trunc: break
        falls += bool(term); rets.append(total); xs.append(env.unwrapped.robot.body_xyz[0])
    print("explore", explore, payload["step"], round(np.mean(rets), 1), round(np.std(rets), 1), "falls", falls, "x", round(np.mean(xs), 2))
