# ruff: noqa
"""Every kept PyBullet policy on its 10 evaluation seeds and 30 held-out ones (arise evaluate --seed 10 --episodes 30)."""
import sys
from pathlib import Path

from arise import api

for path in sorted(Path(sys.argv[1]).glob("step-*.pt")):
    _, agent = api.load_agent(path)
    results = []
    for seed, episodes in ((0, 10), (10, 30)):
        env = api.make_env("humanoid")
        try:
            results.append(api.evaluate(agent, env, episodes=episodes, seed=seed))
        finally:
            env.close()
    ev, held = results
    both = api.Evaluation(ev.episodes + held.episodes)
    print(f"{path.stem} eval {ev.mean:.0f} falls {ev.falls} | held-out {held.mean:.0f} ± {held.std:.0f} falls {held.falls} "
          f"| all 40: {both.mean:.0f} falls {both.falls} dist {both.mean_metric('distance') or 0:.2f}", flush=True)
