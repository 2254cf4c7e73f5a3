# ruff: noqa
"""Kept PyBullet policies on their 10 evaluation seeds and 30 held-out ones (as `arise evaluate --episodes 10`
and `--seed 10 --episodes 30`), with the step at which each fall came.
    python when_policies_fall.py POLICY.pt [POLICY.pt ...]"""
import sys

from arise import api
from arise.bodies import EpisodeTracker, make_probe
from arise.evaluate import EVAL_SEED_OFFSET, run_episode
from arise.runtime import configure

configure(1)
for path in sys.argv[1:]:
    _, agent = api.load_agent(path)
    episodes = []
    for seeds in (range(10), range(10, 40)):  # a fresh env for each, as each `arise evaluate` has its own
        env = api.make_env("humanoid")
        try:
            tracker = EpisodeTracker(make_probe(env))
            episodes += [run_episode(agent, env, seed + EVAL_SEED_OFFSET, tracker) for seed in seeds]
        finally:
            env.close()
    ev, held, both = (api.Evaluation(e) for e in (episodes[:10], episodes[10:], episodes))
    fall_steps = [f"{seed}@{e.length}" for seed, e in enumerate(episodes) if e.terminated]
    print(f"{path}: eval {ev.mean:.0f} falls {ev.falls} | held-out {held.mean:.0f} ± {held.std:.0f} falls {held.falls} "
          f"| all 40: {both.mean:.0f} falls {both.falls}, distance {both.mean_metric('distance') or 0:.2f} m | "
          f"falls (seed@step): {' '.join(fall_steps) or 'none'}", flush=True)
