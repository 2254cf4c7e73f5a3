"""Give the PyBullet humanoid's older replay-memory slots their reward components, so that arise reweighs them too.

python docs/run-logs/sac-humanoid-relabelled-memory/fill_components.py RUN_DIR

A memory saved before the replay memory kept each step's reward components loads with them unknown (NaN), and a
resume that changes reward_weights leaves those rewards at their old weights. This script reconstructs them from
each transition and its stored reward, which holds the run's saved reward_weights (relabel.py's changes included):
- alive: -1 where the step ended the episode by a fall, else +2 (the env ends an episode exactly when it is -1);
- electricity_cost and joints_at_limit_cost: recomputed as relabel.py does (checked against the env first);
- feet_collision_cost: 0 (the humanoid names no ground objects for its feet, so the env never charges it);
- progress: what remains of the stored reward, divided by its weight. Where the electricity cost is not exact
  (a joint speed clipped in the observation) the progress takes its error, so the reward at the saved weights
  stays exactly the stored one.
It checks the reconstruction against the slots whose components the memory recorded, then writes the memory back.
After it, `arise train --resume RUN_DIR --set 'reward_weights={...}'` reweighs every stored reward.
n_step 1 and reward_multiply 1 only (the stored reward is the step's).
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from relabel import COMPONENT_INDEX, COSTS, check_against_the_env, inexact, load_memory, run_config, save_memory

from arise.bodies import BULLET_REWARD_NAMES


def reconstruct(memory: dict, slots: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The five components (BULLET_REWARD_NAMES' order) of the given slots."""
    actions, next_obs = memory["actions"][slots].numpy(), memory["next_obs"][slots].numpy()
    components = np.zeros((len(slots), len(BULLET_REWARD_NAMES)))
    components[:, BULLET_REWARD_NAMES.index("alive")] = np.where(memory["terminated"][slots].numpy() > 0.5, -1.0, 2.0)
    for name, cost in COSTS.items():
        components[:, COMPONENT_INDEX[name]] = cost(actions, next_obs)
    progress = BULLET_REWARD_NAMES.index("progress")
    rest = components @ weights  # the progress column is still 0 here: every other component at its saved weight
    components[:, progress] = (memory["rewards"][slots].numpy().astype(np.float64) - rest) / weights[progress]
    return components


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    args = parser.parse_args()
    config = run_config(args.run)
    weights = np.array([config["reward_weights"].get(name, 1.0) for name in BULLET_REWARD_NAMES])
    for name in COSTS:
        check_against_the_env(name)
    payload, memory, size = load_memory(args.run, config)
    known = ~memory["components"][:size].isnan().any(dim=1).numpy()
    unknown = np.flatnonzero(~known)
    assert unknown.size, "every slot has its components already"

    recorded_slots = np.flatnonzero(known)
    ours, recorded = reconstruct(memory, recorded_slots, weights), memory["components"][recorded_slots].numpy()
    exact = ~inexact("electricity_cost", memory["next_obs"][recorded_slots].numpy())
    worst = np.abs(ours - recorded)[exact].max(axis=0)
    assert (worst < 1e-4).all(), f"the reconstruction differs from the recorded components by up to {worst}"
    print(f"reconstructed components match the {int(exact.sum()):,} recorded exact slots; largest difference per "
          f"component {dict(zip(BULLET_REWARD_NAMES, worst.round(7).tolist(), strict=True))}")

    filled = reconstruct(memory, unknown, weights)
    check = np.abs(filled @ weights - memory["rewards"][unknown].numpy()).max()
    assert check < 1e-4, f"filled components do not sum to the stored rewards (up to {check})"
    memory["components"][unknown] = torch.from_numpy(filled.astype(np.float32))
    print(f"{unknown.size:,} of {size:,} slots given components (weights {weights.tolist()}); mean a step: "
          f"{dict(zip(BULLET_REWARD_NAMES, filled.mean(axis=0).round(3).tolist(), strict=True))}; "
          f"{int(inexact('electricity_cost', memory['next_obs'][unknown].numpy()).sum()):,} with a clipped "
          f"joint speed (their progress carries the electricity cost's error)")
    save_memory(args.run, payload)


if __name__ == "__main__":
    main()
