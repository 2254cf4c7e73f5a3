# ruff: noqa  -- an experiment record, kept as it ran (only its imports re-sorted): see README.md
"""Resume a SAC checkpoint on a memory.pt of the policy's own transitions and train online (env step +
update), printing training-episode lengths per 1000 steps. Variants: actor lr, BC anchor to the resumed actor."""
import argparse
import copy
import time

import numpy as np
import torch

from arise import checkpoint
from arise.algos import make_algorithm
from arise.buffers import ReplayBuffer
from arise.config import RunConfig
from arise.envs import make_env

p = argparse.ArgumentParser()
p.add_argument("--steps", type=int, default=6000)
p.add_argument("--actor-lr", type=float, default=None)
p.add_argument("--anchor", type=float, default=0.0)
p.add_argument("--decay", type=int, default=0, help="anchor falls linearly to 0 over this many steps")
p.add_argument("--mode", default="noise", choices=["noise", "mean"])
p.add_argument("--q0", action="store_true", help="actor maximises min over current and resumed critics")
p.add_argument("--ema", type=float, default=0.0, help="anchor target follows the actor by this Polyak rate per update")
p.add_argument("--critic-lr", type=float, default=None)
p.add_argument("--every", type=int, default=1, help="update every k env steps")
p.add_argument("--noise", type=float, default=0.0)
a = p.parse_args()
torch.set_num_threads(1)
payload = checkpoint.load("/tmp/bak/latest-1900k.pt")
config = RunConfig.model_validate(payload["config"])
agent = make_algorithm(config, payload["obs_dim"], payload["act_dim"], seed=1)
agent.load_state_dict(payload["agent"])
if a.actor_lr: agent.actor_optimizer.lr = a.actor_lr
if a.critic_lr: agent.critic_optimizer.lr = a.critic_lr
mem = ReplayBuffer(config.buffer_size, payload["obs_dim"], payload["act_dim"], 1)
mem.load_state_dict(checkpoint.load("/tmp/bak/memory-1900k.pt")["memory"])
print("memory", len(mem), flush=True)
if a.anchor:
    anchor_actor = copy.deepcopy(agent.actor)
    seen = {}

    traced, backward = agent.actor.sample_traced, agent.actor.sample_backward
    def sample_traced(obs, low=False):
        seen["obs"] = obs
        return traced(obs, low)
    def sample_backward(trace, grad_action, grad_log_prob, low=False):
        action = trace[-1]
        with torch.no_grad():
            if a.mode == "mean":
                target = anchor_actor.deterministic(seen["obs"])
            else:
                mean0, log_std0 = anchor_actor(seen["obs"])[:2]
                target = torch.tanh(mean0 + log_std0.clamp(-20, 2).exp() * trace[3])
        weight = a.anchor * (max(0.0, 1 - state["step"] / a.decay) if a.decay else 1.0)
        grad_action = grad_action + (2 * weight / action.shape[0]) * (action - target)
        grads = backward(trace, grad_action, grad_log_prob, low)
        if a.ema:
            with torch.no_grad():
                for p0, p1 in zip(anchor_actor.parameters(), agent.actor.parameters()):
                    p0.lerp_(p1, a.ema)
        return grads
    agent.actor.sample_traced, agent.actor.sample_backward = sample_traced, sample_backward
if a.q0:
    from arise.algos.twin_critics import critics_step
    from arise.buffers import as_tensors
    from arise.flat import polyak_update, target_copy
    from arise.manual import twin_backward, twin_forward
    critic0 = target_copy(agent.critic)
    self = agent
    counts = {"q0": 0.0}
    @torch.no_grad()
    def update(batch):
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        low, n = self.config.precision == "bf16", rewards.shape[0]
        alpha = self.alpha
        target = self.td_target(rewards, next_obs, terminated, low, discounts)
        q, critic_loss, self.td_errors = critics_step(self.critic, self.critic_optimizer, obs, actions, target, weights, low)
        action, log_prob, actor_trace = self.actor.sample_traced(obs, low)
        inputs = torch.cat([obs, action], dim=1)
        critic, old = self.critic.layers(low), critic0.layers(low)
        q_now, trace = twin_forward(*critic, inputs)
        q_old, trace_old = twin_forward(*old, inputs)
        both = torch.cat([q_now, q_old])  # [4, B]
        which = both.argmin(0)
        masks = torch.nn.functional.one_hot(which, 4).T.float() * (-1.0 / n)
        cols = slice(obs.shape[1], None)
        g1, _ = twin_backward(*critic, trace, masks[:2], weight_grads=False, input_columns=cols)
        g2, _ = twin_backward(*old, trace_old, masks[2:], weight_grads=False, input_columns=cols)
        counts["q0"] = float((which >= 2).float().mean())
        self.actor_optimizer.apply(self.actor.sample_backward(actor_trace, (g1 + g2).float(), alpha.item() / n, low))
        self.alpha_optimizer.apply([-(log_prob + self.target_entropy).mean().reshape(1)])
        polyak_update(self.critic, self.critic_target, self.config.tau)
        return {"q_mean": float(q[0].mean()), "actor_loss": float((alpha * log_prob - both.amin(0)).mean()),
                "entropy": float(-log_prob.mean()), "q0": counts["q0"]}
    agent.update = update
env = make_env(config.env)
rng = np.random.default_rng(1)
state = {'step': 0}
obs, _ = env.reset(seed=12345)
ret, length, done_eps, t0, stats = 0.0, 0, [], time.time(), {}
for step in range(1, a.steps + 1):
    state['step'] = step
    action = agent.act(obs, explore=True)
    if a.noise: action = np.clip(action + rng.normal(0, a.noise, action.shape), -1, 1).astype(np.float32)
    nxt, r, term, trunc, _ = env.step(action)
    mem.remember(obs, action, float(r), nxt, term, trunc)
    ret += r; length += 1; obs = nxt
    if term or trunc or length >= 1000:
        mem.mark_episode_end() if hasattr(mem, "mark_episode_end") and not (term or trunc) else None
        done_eps.append((ret, length)); obs, _ = env.reset(); ret, length = 0.0, 0
    if step % a.every == 0:
        stats = agent.update(mem.samples(config.batch_size))
    if step % 1000 == 0:
        ls = [l for _, l in done_eps] or [length]
        print(f"{step}: episodes {len(done_eps)} mean length {np.mean(ls):.0f} return {np.mean([r for r,_ in done_eps] or [ret]):.0f} "
              f"q {stats.get('q_mean', 0):.1f} actor_loss {stats.get('actor_loss', 0):.1f} ent {stats.get('entropy',0):.1f} q0share {stats.get('q0', 0):.2f} {time.time()-t0:.0f}s", flush=True)
        done_eps = []
