# ruff: noqa  -- an experiment record, kept as it ran (paths of this session's /tmp/exp branches): see README.md
import numpy as np, torch
from arise import checkpoint
from arise.algos import make_algorithm
from arise.buffers import ReplayBuffer
from arise.config import RunConfig
torch.set_num_threads(2)
mem_state = checkpoint.load("/tmp/exp/B/sac-humanoid/checkpoints/memory.pt")["memory"]
for name in ("best.pt", "latest.pt"):
    p = checkpoint.load(f"/tmp/exp/B/sac-humanoid/checkpoints/{name}")
    config = RunConfig.model_validate(p["config"])
    agent = make_algorithm(config, p["obs_dim"], p["act_dim"], seed=0)
    agent.load_state_dict(p["agent"])
    mem = ReplayBuffer(config.buffer_size, p["obs_dim"], p["act_dim"], 0)
    mem.load_state_dict(mem_state)
    n = len(mem)
    torch.manual_seed(0)
    out = []
    for lo, hi, label in ((0, 100_000, "refill"), (100_000, 200_000, "2.0-2.1M"), (200_000, n, "2.1M-")):
        idx = np.random.default_rng(0).integers(lo, hi, 4096)
        b = mem.gather(idx)
        obs, act, rew, nxt, term = (torch.as_tensor(x) for x in b[:5])
        with torch.no_grad():
            q1, q2 = agent.critic(obs, act)
            target = agent.td_target(rew, nxt, term)
            pol_a = agent.actor.deterministic(obs)
            qp = torch.minimum(*agent.critic(obs, pol_a))
        out.append(f"{label}: Q {q1.mean():.1f} target {target.mean():.1f} td^2 {((q1-target)**2).mean():.2f} "
                   f"Q(s,mu) {qp.mean():.1f} falls {term.mean()*100:.2f}% reward {rew.mean():.2f}")
    print(name, p["step"], *out, sep="\n  ")
