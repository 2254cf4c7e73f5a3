"""Count the PyBullet humanoid's joints-at-limit cost `weight` times in rewards its replay memory already holds.

python docs/run-logs/sac-humanoid-relabelled-memory/relabel.py RUN_DIR --weight 3 --first N

A resume that changes reward_weights changes only the transitions stored after it; the memory's older ones keep
the old weighting until they are overwritten. This adds (weight - 1) x the env's joints-at-limit cost to the
rewards of the memory's first N slots (those stored before the weights changed; the memory must not have
wrapped). The cost is -0.1 per joint past 0.99 of its range, read from the transition's next observation as the
env reads it from the same state; before changing anything the script checks that against the env's own reward
component on 3,000 random steps. n_step 1 and reward_multiply 1 only (the stored reward is the step's).
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from arise import checkpoint
from arise.envs import make_env

JOINT_POSITIONS = slice(8, 42, 2)  # HumanoidBulletEnv's observation: 8 of the torso, then (position, speed) x 17


def joints_at_limit_cost(next_obs: np.ndarray) -> np.ndarray:
    return -0.1 * np.count_nonzero(np.abs(next_obs[..., JOINT_POSITIONS]) > 0.99, axis=-1)


def check_against_the_env(steps: int = 3000) -> None:
    env = make_env("humanoid")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        next_obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 17).astype(np.float32))
        component = env.unwrapped.rewards[3]  # alive, progress, electricity, joints at limit, feet collision
        assert joints_at_limit_cost(next_obs) == component, (joints_at_limit_cost(next_obs), component)
        if terminated or truncated:
            env.reset()
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--weight", type=float, required=True)
    parser.add_argument("--first", type=int, required=True, help="slots stored before the weights changed")
    args = parser.parse_args()
    config = checkpoint.load(args.run, mmap=True)["config"]
    assert config["env"] == "humanoid" and config["n_step"] == 1 and config["reward_multiply"] == 1.0, config
    check_against_the_env()
    payload = checkpoint.load(args.run, checkpoint.MEMORY)
    memory = payload["memory"]
    size, position = int(memory["size"]), int(memory["position"])
    assert position == size and size < config["buffer_size"] and args.first <= size, (position, size)
    next_obs = memory["next_obs"][: args.first].numpy()
    cost = joints_at_limit_cost(next_obs)
    extra = (args.weight - 1.0) * cost
    before = memory["rewards"][: args.first].clone()
    memory["rewards"][: args.first] += torch.from_numpy(extra.astype(np.float32))
    print(f"{args.first:,} of {size:,} transitions relabelled: mean reward {before.mean():.3f} -> "
          f"{memory['rewards'][: args.first].mean():.3f}; joints at a limit a step: {-cost.mean() / 0.1:.2f}")
    checkpoint.save({key: value for key, value in payload.items() if key != "format"},
                    checkpoint.resolve(args.run, checkpoint.MEMORY))


if __name__ == "__main__":
    main()
