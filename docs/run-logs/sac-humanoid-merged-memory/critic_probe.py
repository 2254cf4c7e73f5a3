# ruff: noqa  -- an experiment record (paths of this session's /tmp/exp branches)
"""Offline: the committed 2,100k checkpoint's critics trained on a fixed memory, the policy frozen
(actor lr 0) or free; does Q still run away without new data?

    python critic_probe.py MEMORY.pt FIRST:LAST[,FIRST:LAST...] frozen|free UPDATES [SUBSET] [KEY=VALUE...]

The transitions [FIRST, LAST) of each range; SUBSET: that many of them drawn at random (seed 0), 0 for
all; KEY=VALUE: config settings changed for the probe (tau, critic_learning_rate, resume_anchor...).
"""
import os, sys, time
import numpy as np, torch
from arise import checkpoint
from arise.algos import make_algorithm
from arise.buffers import ReplayBuffer
from arise.config import RunConfig

torch.set_num_threads(1)
torch.set_flush_denormal(True)
memory_path, ranges, mode, updates = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
# the 2,100k checkpoint: runs-shared/sac-humanoid's latest.pt when these logs ran (commit 8405893), now in git history
p = checkpoint.load(os.environ.get("CHECKPOINT", "/tmp/exp/merged/sac-humanoid/checkpoints/latest.pt"))
changes = {k: float(v) for k, v in (a.split("=") for a in sys.argv[6:])}
config = RunConfig.model_validate({**p["config"], **changes})
agent = make_algorithm(config, p["obs_dim"], p["act_dim"], seed=0)
agent.load_state_dict(p["agent"])
agent.actor_optimizer.lr, agent.critic_optimizer.lr = config.actor_learning_rate, config.critic_learning_rate
if mode == "frozen":
    agent.actor_optimizer.lr = 0.0
saved = checkpoint.load(memory_path)["memory"]
rows = torch.cat([torch.arange(*map(int, r.split(":"))) for r in ranges.split(",")])
if len(sys.argv) > 5 and int(sys.argv[5]):
    rows = rows[torch.randperm(len(rows), generator=torch.Generator().manual_seed(0))[:int(sys.argv[5])]].sort().values
part = {k: (v[rows] if torch.is_tensor(v) else v) for k, v in saved.items()}
part["size"], part["position"] = len(rows), 0
mem = ReplayBuffer(config.buffer_size, p["obs_dim"], p["act_dim"], 0)
mem.load_state_dict(part)
print(f"{mode}: {len(mem)} transitions of {ranges} of {memory_path}, {updates} updates, {changes}", flush=True)
sums, start = {}, time.time()
for i in range(1, updates + 1):
    for k, v in agent.update(mem.samples(config.batch_size)).items():
        sums[k] = sums.get(k, 0.0) + v
    if i % 2000 == 0:
        print(f"{i:>6} " + " ".join(f"{k} {v / 2000:.4g}" for k, v in sums.items()) + f"  {time.time() - start:.0f} s", flush=True)
        sums = {}
