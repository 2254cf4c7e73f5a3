"""Score the humanoid policy that ships inside the pybullet package on arise's `humanoid` env: a reference only.

python docs/run-logs/sac-humanoid-costs/zoo_policy.py [EPISODES] [SEED]

pybullet_envs/examples/enjoy_TF_HumanoidBulletEnv_v0_2017may.py holds the weights of a 44-256-128-17 ReLU policy
(Roboschool's 2017 agent zoo, ported). That example imports the old `gym`, so this script reads the weights out of
its source and plays the policy through arise's own evaluation (the same episode seeds, falls and body metrics as
`arise train` reports). Nothing of it enters arise: it shows what return a trained walk earns on this body, and
which per-step components that return is made of.
"""

import sys
from pathlib import Path

import numpy as np
import pybullet

from arise import runtime
from arise.bodies import BULLET_REWARD_NAMES, EpisodeTracker, make_probe
from arise.envs import make_env
from arise.evaluate import evaluate

EXAMPLE = Path(pybullet.__file__).parent / "pybullet_envs/examples/enjoy_TF_HumanoidBulletEnv_v0_2017may.py"


def zoo_weights() -> dict[str, np.ndarray]:
    source = EXAMPLE.read_text().replace("import gym\n", "").replace("import pybullet_envs\n", "")
    namespace: dict = {"__name__": "zoo"}  # not "__main__": its main() would open a window
    exec(compile(source, str(EXAMPLE), "exec"), namespace)
    return {k: v for k, v in namespace.items() if k.startswith("weights_")}


class ZooPolicy:
    """The example's SmallReactivePolicy, its actions clipped to the action space as the env clips them."""

    obs_dim, act_dim = 44, 17

    def __init__(self) -> None:
        self.w = zoo_weights()

    def reset_noise(self) -> None:
        pass

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        x = np.array(obs, dtype=np.float64)
        x[0] += -1.4 + 0.8  # the example's shift of the height entry (Roboschool's body stood at another z)
        x = np.maximum(x @ self.w["weights_dense1_w"] + self.w["weights_dense1_b"], 0.0)
        x = np.maximum(x @ self.w["weights_dense2_w"] + self.w["weights_dense2_b"], 0.0)
        return np.clip(x @ self.w["weights_final_w"] + self.w["weights_final_b"], -1.0, 1.0).astype(np.float32)


def main() -> None:
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    runtime.configure(1)
    env = make_env("humanoid")
    env.reset(seed=seed)  # PyBullet builds its body at the first reset; the probe needs it
    result = evaluate(ZooPolicy(), env, episodes, seed, EpisodeTracker(make_probe(env)))
    print(result.summary())
    steps = sum(e.length for e in result.episodes)
    for name in BULLET_REWARD_NAMES:
        total = sum(e.metrics[f"reward_{name}"] for e in result.episodes)
        print(f"  {name}: {total / steps:+.3f} a step")
    print("  returns", np.round(result.returns).astype(int).tolist(), "lengths", [e.length for e in result.episodes])
    standing = [e for e in result.episodes if not e.terminated]
    if standing:
        print(f"  the {len(standing)} that stood: return {np.mean([e.reward for e in standing]):.1f}, distance "
              f"{np.mean([e.metrics['distance'] for e in standing]):.2f} m, speed "
              f"{np.mean([e.metrics['speed'] for e in standing]):.2f} m/s")


if __name__ == "__main__":
    main()
