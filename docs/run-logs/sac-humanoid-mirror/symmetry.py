"""How crooked and how lopsided a PyBullet humanoid policy walks: run-log for mirror_augmentation.

python docs/run-logs/sac-humanoid-mirror/symmetry.py POLICY... [--episodes N]

POLICY: a checkpoint, run directory or policy file, or `zoo` (the policy bundled with pybullet, see
../sac-humanoid-costs/zoo_policy.py). Each plays the first N episodes of `arise evaluate` and prints, over their
steps: the mean roll (rad) and the mean sine of the angle to the target (a walk straight at the target, upright,
has both near 0), and how far the policy is from mirror-equivariant on its own states, mean |pi(Ms) - M pi(s)|,
beside the mean |pi(s) - pi(s')| between two of its states drawn at random (what "far" means for it); then the mean
over episodes of |the episode's mean roll| and how many lean to + (a mirror-equivariant policy's lopsided gait comes
in mirror twins, and the signed mean averages them away).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from arise import runtime
from arise.envs import make_env
from arise.evaluate import EVAL_SEED_OFFSET, load_agent
from arise.mirror import MIRRORS

sys.path.insert(0, str(Path(__file__).parent.parent / "sac-humanoid-costs"))
from zoo_policy import ZooPolicy  # a sibling run-log directory's script

MIRROR = MIRRORS["HumanoidBulletEnv-v0"]
ROLL, SIN_TO_TARGET = 6, 1  # observation entries (WalkerBase.calc_state)


def visited_states(agent, episodes: int) -> list[np.ndarray]:
    """Each episode's states."""
    env, episode_states = make_env("humanoid"), []
    for seed in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED_OFFSET + seed)  # a seed-0 run's `arise evaluate` episodes
        done, states = False, []
        while not done:
            states.append(obs)
            obs, _, terminated, truncated, _ = env.step(agent.act(obs, explore=False))
            done = terminated or truncated
        episode_states.append(np.array(states))
    env.close()
    return episode_states


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("policies", nargs="+")
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()
    runtime.configure(1)
    for name in args.policies:
        agent = ZooPolicy() if name == "zoo" else load_agent(name)[1]
        episodes = visited_states(agent, args.episodes)
        states = np.concatenate(episodes)
        # an equivariant policy may lean either way, one episode to the left, the next to the right
        leans = np.array([episode[:, ROLL].mean() for episode in episodes])
        actions = np.array([agent.act(s, explore=False) for s in states])
        mirrored = np.array([agent.act(s, explore=False) for s in MIRROR.obs(states)])
        equivariance = np.abs(mirrored - MIRROR.actions(actions)).mean()
        spread = np.abs(actions - actions[np.random.default_rng(0).permutation(len(actions))]).mean()
        print(f"{name}: {len(states)} steps; roll {states[:, ROLL].mean():+.3f} rad, sin(angle to target) "
              f"{states[:, SIN_TO_TARGET].mean():+.3f}; |pi(Ms) - M pi(s)| {equivariance:.3f} "
              f"(|pi(s) - pi(s')| {spread:.3f}); episodes' mean |roll| {np.abs(leans).mean():.3f}, "
              f"{(leans > 0).sum()} of {len(leans)} leaning +")


if __name__ == "__main__":
    main()
