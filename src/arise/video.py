"""Headless recording of one deterministic episode, in an env built only for rendering."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # MuJoCo renders off-screen through Mesa's EGL

from PIL import Image

from arise.algos import Algorithm
from arise.envs import make_env
from arise.evaluate import EVAL_SEED_OFFSET


def record_episode(agent: Algorithm, env_name: str, out: Path, seed: int, fps: int = 30,
                   max_steps: int = 1000) -> tuple[float, int]:
    """Write a GIF of one episode; returns (return, length)."""
    env = make_env(env_name, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=seed + EVAL_SEED_OFFSET)
        agent.reset_noise()
        frames = [env.render()]
        total, length = 0.0, 0
        for _ in range(max_steps):
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, explore=False))
            total += float(reward)
            length += 1
            frames.append(env.render())
            if terminated or truncated:
                break
    finally:
        env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(frame) for frame in frames if frame is not None]
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return total, length
