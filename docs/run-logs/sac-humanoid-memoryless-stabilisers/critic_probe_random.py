# ruff: noqa  -- an experiment record (this session's /tmp/exp paths)
"""Offline probe: a memory gathered by the 2,100k policy with a share of uniformly random actions;
does a free actor still run Q away on it? python probe_eps.py STEPS EPS UPDATES"""
import os, sys, time
import numpy as np, torch
from arise import checkpoint
from arise.algos import make_algorithm
from arise.buffers import ReplayBuffer
from arise.config import RunConfig
from arise.envs import make_env

torch.set_num_threads(1)
torch.set_flush_denormal(True)
steps, eps, updates = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
p = checkpoint.load(os.environ.get("CHECKPOINT", "/tmp/exp/merged/sac-humanoid/checkpoints/latest.pt"))
config = RunConfig.model_validate(p["config"])
agent = make_algorithm(config, p["obs_dim"], p["act_dim"], seed=0)
agent.load_state_dict(p["agent"])
agent.actor_optimizer.lr, agent.critic_optimizer.lr = config.actor_learning_rate, config.critic_learning_rate
mem = ReplayBuffer(config.buffer_size, p["obs_dim"], p["act_dim"], 0)
env, rng = make_env(config.env), np.random.default_rng(0)
obs, _ = env.reset(seed=0)
falls = episodes = randoms = 0
t0 = time.time()
for i in range(steps):
    if rng.random() < eps:
        action, randoms = rng.uniform(-1, 1, p["act_dim"]).astype(np.float32), randoms + 1
    else:
        action = agent.act(obs, explore=True)
    nxt, r, term, trunc, _ = env.step(action)
    mem.remember(obs, action, float(r) * config.reward_multiply, nxt, term, trunc)
    obs = nxt
    if term or trunc:
        falls, episodes = falls + int(term), episodes + 1
        obs, _ = env.reset()
print(f"gathered {steps} steps (eps {eps}: {randoms} random) in {time.time() - t0:.0f} s: {episodes} episodes, "
      f"{falls} falls, mean reward {mem.rewards[:len(mem)].mean():.3f}", flush=True)
sums, start = {}, time.time()
for i in range(1, updates + 1):
    for k, v in agent.update(mem.samples(config.batch_size)).items():
        sums[k] = sums.get(k, 0.0) + v
    if i % 2000 == 0:
        print(f"{i:>6} " + " ".join(f"{k} {v / 2000:.4g}" for k, v in sums.items()) + f"  {time.time() - start:.0f} s", flush=True)
        sums = {}
