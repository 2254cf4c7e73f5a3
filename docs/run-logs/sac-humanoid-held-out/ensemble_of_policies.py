# ruff: noqa
"""Mean action of several kept PyBullet policies, on the 10 evaluation seeds and 30 held-out ones."""
import sys
from pathlib import Path

import numpy as np

from arise import api
from arise.bodies import EpisodeTracker, make_probe

class Ensemble:
    def __init__(self, agents):
        self.agents = agents
        self.obs_dim, self.act_dim = agents[0].obs_dim, agents[0].act_dim

    def act(self, obs, explore=False):
        return np.mean([a.act(obs, explore=False) for a in self.agents], axis=0)

    def reset_noise(self):
        pass

root = Path("/tmp/exp/P3/sac-humanoid/checkpoints/policies")
agents = [api.load_agent(root / f"step-{s}000.pt")[1] for s in sys.argv[1].split(",")]
ens = Ensemble(agents)
results = []
for seed, episodes in ((0, 10), (10, 30)):
    env = api.make_env("humanoid")
    try:
        results.append(api.evaluate(ens, env, episodes=episodes, seed=seed, tracker=EpisodeTracker(make_probe(env))))
    finally:
        env.close()
ev, held = results
both = api.Evaluation(ev.episodes + held.episodes)
print(f"{sys.argv[1]}: eval {ev.mean:.0f} ± {ev.std:.0f} falls {ev.falls} | held-out {held.mean:.0f} ± {held.std:.0f} "
      f"falls {held.falls} | all 40: {both.mean:.0f} falls {both.falls} dist {both.mean_metric('distance'):.2f}", flush=True)
