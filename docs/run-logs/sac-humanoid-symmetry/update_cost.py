"""Bare SAC update ms on the PyBullet humanoid, without and with symmetry_loss 4, on the same sampled batches;
then the symmetry term alone (SAC._symmetry), its signed permutations, and one actor mean pass.

    python docs/run-logs/sac-humanoid-symmetry/update_cost.py     # pause any training first: one core each
"""

import time
from pathlib import Path
from tempfile import TemporaryDirectory

import torch

from arise.config import load
from arise.train import Trainer

SETTINGS = ["device=cpu", "plot=none", "threads=1", "steps=1000", "epochs=1", "warm_up=1000", "random_warm_up=true",
            "eval_interval=0", "eval_episodes=1", "reset=false", "buffer_size=100000"]


def ms(call, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        call()
    return (time.perf_counter() - start) / repeats * 1e3


def report(extra: list[str]) -> None:
    with TemporaryDirectory() as runs:
        trainer = Trainer(load("sac/humanoid", [*SETTINGS, *extra]), Path(runs) / "bench")
        trainer.run()  # 1,000 random steps into the memory
    agent = trainer.agent
    batches = [trainer.memory.samples(256) for _ in range(300)]
    for batch in batches[:20]:
        agent.update(batch)
    timed = iter(batches[20:])
    print(f"{extra or 'plain'}: update {ms(lambda: agent.update(next(timed)), 280):.2f} ms")
    if extra:
        obs = torch.as_tensor(batches[0].obs)
        mean = agent.actor.mean_traced(obs, False)[0]
        mirror_obs, mirror_actions = agent.mirror
        print(f"  symmetry term {ms(lambda: agent._symmetry(obs, mean, False), 200):.2f} ms, signed permutations "
              f"{ms(lambda: (mirror_obs(obs), mirror_actions(mean)), 200):.3f} ms, actor mean pass "
              f"{ms(lambda: agent.actor.mean_traced(obs, False), 200):.2f} ms")


torch.set_num_threads(1)
report([])
report(["symmetry_loss=4"])
