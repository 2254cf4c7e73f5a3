"""One deterministic PyBullet humanoid episode per checkpoint: how hard its actions push and which joints sit at limits.

python docs/run-logs/sac-humanoid-costs/gait.py RUN_DIR[:CHECKPOINT] [RUN_DIR[:CHECKPOINT] ...]   (default best.pt)

`zoo` in place of a run plays the policy bundled with pybullet (zoo_policy.py), for comparison.

The env's joints-at-limit cost is 0.1 per joint past 0.99 of its range, each step; its electricity cost is 8.5 x mean
|action x joint speed| + 0.425 x mean action² (the joint speeds scaled as the observation scales them), printed
joint by joint for the six costliest. Each joint's mean position over the episode shows the posture.
"""

import sys
from typing import Any

import numpy as np
from zoo_policy import ZooPolicy

from arise import runtime
from arise.bodies import EpisodeTracker, make_probe
from arise.envs import make_env
from arise.evaluate import load_agent, run_episode

SEED = 12345


class ActionRecorder:
    """The agent as run_episode plays it, keeping each action."""

    def __init__(self, agent: Any) -> None:
        self.agent, self.actions = agent, []

    def reset_noise(self) -> None:
        self.agent.reset_noise()

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        action = self.agent.act(obs, explore=explore)
        self.actions.append(np.asarray(action, dtype=np.float64))
        return action


class JointRecorder(EpisodeTracker):
    """The body's metrics, and each step's joint (position, speed), both scaled to the joint's range."""

    def __init__(self, env: Any) -> None:
        super().__init__(make_probe(env))
        self.robot, self.joints = env.unwrapped.robot, []

    def step(self, info: dict[str, Any]) -> None:
        super().step(info)
        self.joints.append([j.current_relative_position() for j in self.robot.ordered_joints])


runtime.configure(1)
for spec in sys.argv[1:]:
    path, _, which = spec.partition(":")
    agent = ZooPolicy() if spec == "zoo" else load_agent(path, which or "best.pt")[1]
    env = make_env("humanoid")
    player, recorder = ActionRecorder(agent), JointRecorder(env)
    episode = run_episode(player, env, SEED, recorder)
    a, joints = np.array(player.actions), np.array(recorder.joints, dtype=np.float64)
    v, limit = joints[:, :, 1], np.abs(joints[:, :, 0]) > 0.99
    lag1 = np.mean([np.corrcoef(a[:-1, i], a[1:, i])[0, 1] for i in range(a.shape[1])])
    print(f"{spec}: {episode.length} steps, return {episode.reward:.0f}; mean |a| {np.abs(a).mean():.2f}, |a| > 0.95 "
          f"{(np.abs(a) > 0.95).mean():.1%}, mean |a(t+1) - a(t)| {np.abs(np.diff(a, axis=0)).mean():.2f}, "
          f"lag-1 autocorrelation {lag1:.2f}, mean |a x v| {np.abs(a * v).mean():.3f}, "
          f"joints at limit {limit.sum(1).mean():.1f} a step")
    names = [j.joint_name for j in recorder.robot.ordered_joints]
    print("  share of steps at a limit: " + ", ".join(f"{n} {s:.0%}" for n, s in zip(names, limit.mean(0), strict=True)
                                                    if s >= 0.05))
    print("  mean position (-1..1 of its range): " + ", ".join(
        f"{n} {p:+.2f}" for n, p in zip(names, joints[:, :, 0].mean(0), strict=True)))
    electricity = (8.5 * np.abs(a * v) + 0.425 * a**2).mean(0) / len(names)  # the env's cost, joint by joint
    print(f"  electricity cost a step {electricity.sum():.3f}, by joint: " + ", ".join(
        f"{names[i]} {electricity[i]:.3f}" for i in np.argsort(-electricity)[:6]))
    env.close()
