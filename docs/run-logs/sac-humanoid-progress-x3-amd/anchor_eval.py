# ruff: noqa
"""Deterministic evaluation (the training's seeds) of a checkpoint's actor and of its trailing copy (anchor)."""
import sys, numpy as np, torch
from arise import checkpoint
from arise.evaluate import agent_from_payload, evaluate
from arise.envs import make_env
from arise.bodies import EpisodeTracker, make_probe
path = sys.argv[1]
payload = checkpoint.load(path, sys.argv[2] if len(sys.argv) > 2 else "latest.pt")
cfg, agent = agent_from_payload(payload, path)
env = make_env(cfg.env); tracker = EpisodeTracker(make_probe(env))
def report(name):
    e = evaluate(agent, env, 10, cfg.seed, tracker)
    print(name, payload["step"], e.summary(), flush=True)
    return e
report("actor ")
anchor = payload["agent"].get("anchor")
if anchor is not None:
    agent.actor.load_state_dict(anchor)
    report("anchor")
