# ruff: noqa
"""Give a checkpoint without its replay memory one assembled from its sibling branches' memories.

Eleventh session: every branch resumed from the PyBullet run's 1,900k checkpoint (each with a 100k
refill of one policy) kept its memory.pt on this machine's disk. Their transitions differ from one
branch to the next once the branches' settings part; together they hold ~0.94M transitions of ~8
policies near the 1,900k one, falls included (the branch whose pull was released fell 220 times).
This writes them, de-duplicated, oldest first (B, the branch the checkpoint comes from, last), as
RUN/checkpoints/memory.pt, and stamps RUN/checkpoints/latest.pt so that `arise train --resume RUN`
loads it instead of refilling. A one-off for that question (does a broad memory keep the critics
from diverging?), not a feature.

    python docs/run-logs/sac-humanoid-merged-memory/merge_memories.py RUN
"""
import sys
from pathlib import Path

import torch

from arise import checkpoint

EXP = Path("/tmp/exp")
# (memory.pt, first transition of its own; what precedes it is the same as B's, to the digit)
PARTS = [
    (EXP / "lr/checkpoints/memory.pt", 0),  # the 1,800k policy's refill (the first resume)
    (EXP / "E/sac-humanoid/checkpoints/memory.pt", 0),  # refill with action noise <= 0.5, then its updates
    (EXP / "F/sac-humanoid/checkpoints/memory.pt", 0),  # refill with action noise <= 1.0, then its updates
    (EXP / "C/sac-humanoid/checkpoints/memory.pt", 100_002),  # benchmark branch
    (EXP / "D/sac-humanoid/checkpoints/memory.pt", 150_001),  # the pull released after 50k: falls
    (EXP / "G/sac-humanoid/checkpoints/memory.pt", 100_001),  # float32 updates
    (EXP / "B/sac-humanoid/checkpoints/memory.pt", 0),  # temperature held: the checkpoint's own branch, to 2,150k
]
ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")


def main(run: Path) -> None:
    latest = run / checkpoint.CHECKPOINT_DIR / checkpoint.LATEST
    payload = checkpoint.load(latest)
    memories = [(torch.load(path, weights_only=True, mmap=True)["memory"], start) for path, start in PARTS]
    merged = {name: torch.cat([m[name][start:] for m, start in memories]) for name in ARRAYS}
    size = len(merged["rewards"])
    capacity = payload["config"]["buffer_size"]
    assert size <= capacity, (size, capacity)
    for (m, start), (path, _) in zip(memories, PARTS):
        n = len(m["rewards"]) - start
        print(f"{path.relative_to(EXP).parts[0]:>4}: {n:>7} transitions, falls {int(m['terminated'][start:].sum()):>4}, "
              f"reward {float(m['rewards'][start:].mean()):.3f} a step")
    print(f"merged: {size} transitions, falls {int(merged['terminated'].sum())} "
          f"({100 * float(merged['terminated'].mean()):.3f} %)")
    state = {**merged, "position": size % capacity, "size": size, "rng": memories[-1][0]["rng"]}
    checkpoint.save({"step": payload["step"], "memory": state}, latest.parent / checkpoint.MEMORY)
    payload.pop("format")
    checkpoint.save({**payload, "memory_step": payload["step"]}, latest)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
