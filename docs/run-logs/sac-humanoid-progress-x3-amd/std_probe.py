# ruff: noqa
import sys, numpy as np, torch
from arise.evaluate import load_agent
from arise.envs import make_env
from arise.nets import LOG_STD_MIN, LOG_STD_MAX
cfg, agent = load_agent(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "latest.pt")
print("alpha", float(agent.log_alpha.exp()))
env = make_env(cfg.env); obs, _ = env.reset(seed=123); stds = []; means = []
for t in range(1000):
    o = torch.as_tensor(obs, dtype=torch.float32)[None]
    with torch.no_grad():
        _, mean, raw = agent.actor._traced_heads(o, False)
    std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
    stds.append(std.numpy()[0]); means.append(mean.numpy()[0])
    obs, r, term, trunc, _ = env.step(agent.act(obs, explore=False))
    if term or trunc: print("ended", t, term); break
s = np.array(stds); m = np.array(means)
print("std (pre-tanh) median per joint", np.median(s, 0).round(3))
print("mean |mu|", np.abs(m).mean().round(2), "share |mu|>2", (np.abs(m) > 2).mean().round(2))
