"""One deterministic PyBullet humanoid episode per checkpoint: how hard its actions push and which joints sit at limits.

python docs/run-logs/sac-humanoid-costs/gait.py RUN_DIR[:CHECKPOINT] [RUN_DIR[:CHECKPOINT] ...]   (default best.pt)

The env's joints-at-limit cost is 0.1 per joint past 0.99 of its range, each step; its electricity cost grows with
|action x joint speed| (and a stall term with action squared).
"""

import sys

import numpy as np

from arise import runtime
from arise.envs import make_env
from arise.evaluate import load_agent

SEED = 12345
runtime.configure(1)
for spec in sys.argv[1:]:
    path, _, which = spec.partition(":")
    _, agent = load_agent(path, which or "best.pt")
    env = make_env("humanoid")
    robot = env.unwrapped.robot
    obs, _ = env.reset(seed=SEED)
    actions, speeds, at_limit, total = [], [], [], 0.0
    for _ in range(1000):
        action = agent.act(obs, explore=False)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += reward
        joints = np.array([j.current_relative_position() for j in robot.ordered_joints], dtype=np.float64)
        actions.append(np.asarray(action, dtype=np.float64))
        speeds.append(joints[:, 1])
        at_limit.append(np.abs(joints[:, 0]) > 0.99)
        if terminated or truncated:
            break
    a, v, limit = np.array(actions), np.array(speeds), np.array(at_limit)
    lag1 = np.mean([np.corrcoef(a[:-1, i], a[1:, i])[0, 1] for i in range(a.shape[1])])
    print(f"{spec}: {len(a)} steps, return {total:.0f}; mean |a| {np.abs(a).mean():.2f}, |a| > 0.95 "
          f"{(np.abs(a) > 0.95).mean():.1%}, mean |a(t+1) - a(t)| {np.abs(np.diff(a, axis=0)).mean():.2f}, "
          f"lag-1 autocorrelation {lag1:.2f}, mean |a x v| {np.abs(a * v).mean():.3f}, "
          f"joints at limit {limit.sum(1).mean():.1f} a step")
    names = [j.joint_name for j in robot.ordered_joints]
    print("  share of steps at a limit: " + ", ".join(f"{n} {s:.0%}" for n, s in zip(names, limit.mean(0), strict=True)
                                                    if s >= 0.05))
    env.close()
