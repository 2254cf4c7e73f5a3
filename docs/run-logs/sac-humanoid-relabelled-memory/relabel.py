"""Weigh one of the PyBullet humanoid's reward components anew in rewards its replay memory already holds.

python docs/run-logs/sac-humanoid-relabelled-memory/relabel.py RUN_DIR --component joints_at_limit_cost \
    --weight 3 --first N
python docs/run-logs/sac-humanoid-relabelled-memory/relabel.py RUN_DIR --component electricity_cost \
    --weight 2 --first N

For memories saved before the replay memory kept each step's reward components (arise now reweighs those itself on
a resume that changes reward_weights). This adds (weight - old_weight) x the component to the rewards of the
memory's first N slots (those stored with old_weight and without their components; the memory must not have
wrapped), the component recomputed from the transition as the env computes it from the same state:
- joints_at_limit_cost: -0.1 per joint past 0.99 of its range, read from the next observation;
- electricity_cost: -8.5 x mean |action x joint speed| - 0.425 x mean action², the speeds read from the next
  observation (the env's, scaled as it scales them; the observation clips them at ±5, so a step with a faster
  joint is not exact, and the script counts those).
Before changing anything the script checks the formula against the env's own component on 3,000 random steps,
and against the memory's record of it where the memory has one.
n_step 1 and reward_multiply 1 only (the stored reward is the step's).
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from arise import checkpoint
from arise.bodies import BULLET_REWARD_NAMES
from arise.envs import make_env

# HumanoidBulletEnv's observation: 8 of the torso, then (position, speed) x 17, then the two feet's contacts
JOINT_POSITIONS, JOINT_SPEEDS = slice(8, 42, 2), slice(9, 42, 2)
COMPONENT_INDEX = {name: BULLET_REWARD_NAMES.index(name) for name in ("electricity_cost", "joints_at_limit_cost")}


def joints_at_limit_cost(actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    return -0.1 * np.count_nonzero(np.abs(next_obs[..., JOINT_POSITIONS]) > 0.99, axis=-1)


def electricity_cost(actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    actions = actions.astype(np.float64)
    return (-8.5 * np.abs(actions * next_obs[..., JOINT_SPEEDS]).mean(axis=-1)
            - 0.425 * np.square(actions).mean(axis=-1))


COSTS = {"joints_at_limit_cost": joints_at_limit_cost, "electricity_cost": electricity_cost}


def check_against_the_env(component: str, steps: int = 3000) -> None:
    env = make_env("humanoid")
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    worst, clipped = 0.0, 0
    for _ in range(steps):
        action = rng.uniform(-1, 1, 17).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(action)
        ours, env_value = COSTS[component](action, next_obs), env.unwrapped.rewards[COMPONENT_INDEX[component]]
        if inexact(component, next_obs):
            clipped += 1
        else:
            worst = max(worst, abs(float(ours) - env_value))
        if terminated or truncated:
            env.reset()
    env.close()
    assert worst < 1e-5, f"{component} recomputed differs from the env's by up to {worst}"
    print(f"{component}: the formula matches the env's on {steps - clipped:,} random steps (largest difference "
          f"{worst:.1e}); {clipped} not exact (a joint speed clipped in the observation) left out")


def inexact(component: str, next_obs: np.ndarray) -> np.ndarray:
    """Where the recomputed component cannot be exact: electricity where a joint speed is clipped at ±5."""
    if component != "electricity_cost":
        return np.zeros(next_obs.shape[:-1], dtype=bool)
    return (np.abs(next_obs[..., JOINT_SPEEDS]) >= 5.0).any(axis=-1)


def run_config(run: Path) -> dict:
    """The run's saved configuration; the scripts here serve one-step humanoid memories only."""
    config = checkpoint.load(run, mmap=True)["config"]
    assert config["env"] == "humanoid" and config["n_step"] == 1 and config["reward_multiply"] == 1.0, config
    return config


def load_memory(run: Path, config: dict) -> tuple[dict, dict, int]:
    """The memory file's payload, its memory and its size; a memory that wrapped has lost the slot order."""
    payload = checkpoint.load(run, checkpoint.MEMORY)
    memory = payload["memory"]
    size, position = int(memory["size"]), int(memory["position"])
    assert position == size < config["buffer_size"], f"the memory must not have wrapped ({position}, {size})"
    return payload, memory, size


def save_memory(run: Path, payload: dict) -> None:
    """Write the memory file back as arise reads it (the checkpoint format's own key is added by save)."""
    checkpoint.save({key: value for key, value in payload.items() if key != "format"},
                    checkpoint.resolve(run, checkpoint.MEMORY))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--component", choices=sorted(COSTS), required=True)
    parser.add_argument("--weight", type=float, required=True, help="the component's new weight")
    parser.add_argument("--old-weight", type=float, default=1.0, help="the weight the first N rewards hold")
    parser.add_argument("--first", type=int, required=True, help="slots stored with old_weight")
    args = parser.parse_args()
    config = run_config(args.run)
    check_against_the_env(args.component)
    payload, memory, size = load_memory(args.run, config)
    assert args.first <= size, (args.first, size)
    known = ~memory["components"].isnan().any(dim=1) if "components" in memory else torch.zeros(size, dtype=torch.bool)
    assert not known[: args.first].any(), "slots that kept their components: a resume reweighs those itself"
    cost = COSTS[args.component](memory["actions"].numpy(), memory["next_obs"].numpy())
    if known.any():  # the memory's own record of the component, where it has one, checks the formula again
        recorded = memory["components"][known, COMPONENT_INDEX[args.component]].numpy()
        exact = ~inexact(args.component, memory["next_obs"][known].numpy())
        worst = np.abs(cost[known.numpy()] - recorded)[exact].max()
        assert worst < 1e-5, f"the formula differs from the memory's recorded {args.component} by up to {worst}"
        print(f"the formula matches the {int(exact.sum()):,} recorded {args.component}s "
              f"(largest difference {worst:.1e})")
    cost = cost[: args.first]
    before = memory["rewards"][: args.first].clone()
    memory["rewards"][: args.first] += torch.from_numpy(((args.weight - args.old_weight) * cost).astype(np.float32))
    print(f"{args.first:,} of {size:,} transitions relabelled: mean reward {before.mean():.3f} -> "
          f"{memory['rewards'][: args.first].mean():.3f}; mean {args.component} a step {cost.mean():.3f}; "
          f"{int(inexact(args.component, memory['next_obs'][: args.first].numpy()).sum()):,} not exact")
    save_memory(args.run, payload)


if __name__ == "__main__":
    main()
