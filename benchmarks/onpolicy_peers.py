"""arise's PPO and TRPO against their peers, Stable-Baselines3's PPO and sb3-contrib's TRPO, with the same
hyperparameters (arise's ppo/<body> and trpo/<body> presets, RL Zoo's values, translated key for key), env steps and
seeds, measured in one run: steps/s of each side by side and their ratio (goal: arise >= 2x), and the final return
of each, as its mean over the seeds with a 95% bootstrap interval. Both are scored the same way: arise's
deterministic evaluation episodes (seeds 10,000 + i) on a fresh env, the peers' observations normalised by their
VecNormalize statistics. steps/s counts training only: arise's rollouts and updates, the peers' learn().

    python benchmarks/onpolicy_peers.py --steps 20000 --seeds 0          # a smoke check, a few minutes
    python benchmarks/onpolicy_peers.py --seeds 0 1 2                     # the full comparison: each preset's steps

Both use --threads torch threads (1: on 2 cores the second thread beside a busy core crawls). Needs the bench extra:
pip install -e '.[bench]'.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import numpy as np
import torch

from arise.config import RunConfig, load
from arise.envs.bodies import EpisodeTracker, make_probe
from arise.envs.registry import make_env
from arise.studies.aggregate import bootstrap_ci
from arise.training.evaluation import evaluate
from arise.training.run import train

BODIES = ("inverted-pendulum", "walker2d", "bipedal")


def arise_run(config: RunConfig, root: Path) -> tuple[float, float]:
    """(steps/s of its rollouts and updates, final evaluation's mean return)."""
    result = train(config, root, f"{config.algorithm}-{config.env}-s{config.seed}")
    seconds = sum(row["time/rollout_s"] + row["time/update_s"] for row in result.history)
    return config.total_steps / seconds, result.evaluations[-1][1].mean


def peer_model(config: RunConfig, env: Any) -> Any:
    """SB3's PPO or sb3-contrib's TRPO with the config's values under their names."""
    from torch import nn

    policy_kwargs = {"net_arch": {"pi": config.actor_layers, "vf": config.critic_layers},
                     "activation_fn": {"tanh": nn.Tanh, "relu": nn.ReLU}[config.activation],
                     "ortho_init": config.ortho_init, "log_std_init": config.log_std_init}
    shared = {"n_steps": config.steps // config.n_envs, "batch_size": config.batch_size, "gamma": config.gamma,
              "gae_lambda": config.gae_lambda, "policy_kwargs": policy_kwargs, "seed": config.seed, "device": "cpu",
              "verbose": 0}
    if config.algorithm == "ppo":
        from stable_baselines3 import PPO

        if config.actor_learning_rate != config.critic_learning_rate:
            raise SystemExit(f"{config.env}: SB3's PPO has one learning rate; the preset gives two")
        return PPO("MlpPolicy", env, learning_rate=config.actor_learning_rate, n_epochs=config.n_epochs,
                   clip_range=config.clip_range, ent_coef=config.ent_coef,
                   vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm, **shared)
    from sb3_contrib import TRPO

    return TRPO("MlpPolicy", env, learning_rate=config.critic_learning_rate, n_critic_updates=config.value_iterations,
                cg_max_steps=config.cg_iterations, cg_damping=config.cg_damping, target_kl=config.max_kl,
                line_search_shrinking_factor=config.line_search_shrink, line_search_max_iter=config.line_search_steps,
                **shared)


class PeerActor:
    """A trained peer as arise's evaluation plays it: deterministic actions on its normalised observations."""

    def __init__(self, model: Any, normalizer: Any) -> None:
        self.model, self.normalizer = model, normalizer
        self.obs_dim, self.act_dim = model.observation_space.shape[0], model.action_space.shape[0]

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        scaled = self.normalizer.normalize_obs(obs) if self.normalizer is not None else obs
        return self.model.predict(scaled, deterministic=not explore)[0]

    def reset_noise(self) -> None:
        pass


def peer_run(config: RunConfig, episodes: int) -> tuple[float, float]:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env = make_vec_env(lambda: make_env(config.env), n_envs=config.n_envs, seed=config.seed, vec_env_cls=DummyVecEnv)
    normalizer = None
    if config.obs_normalization or config.normalize_reward:  # RL Zoo's `normalize`, its gamma the algorithm's
        env = normalizer = VecNormalize(env, norm_obs=config.obs_normalization, norm_reward=config.normalize_reward,
                                        gamma=config.gamma)
    model = peer_model(config, env)
    started = time.perf_counter()
    model.learn(total_timesteps=config.total_steps)
    seconds = time.perf_counter() - started
    if normalizer is not None:
        normalizer.training = False
    evaluation_env = make_env(config.env)
    try:
        result = evaluate(PeerActor(model, normalizer), evaluation_env, episodes, config.seed,
                          EpisodeTracker(make_probe(evaluation_env)))
    finally:
        evaluation_env.close()
        env.close()
    return config.total_steps / seconds, result.mean


def interval(values: list[float]) -> str:
    mean = float(np.mean(values))
    if len(values) < 2:
        return f"{mean:8.1f}"
    low, high = bootstrap_ci(np.array(values))
    return f"{mean:8.1f} [{low:.1f}, {high:.1f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithms", nargs="+", default=["ppo", "trpo"], choices=["ppo", "trpo"])
    parser.add_argument("--bodies", nargs="+", default=list(BODIES))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=None, help="env steps a run (default: its preset's)")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes a final score")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    # SB3's note that a rollout smaller than batch_size makes one short minibatch: arise does the same (min of both)
    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
    rows = []
    with TemporaryDirectory() as root:
        for algorithm in args.algorithms:
            for body in args.bodies:
                preset = load(f"{algorithm}/{body}")
                epochs = math.ceil(args.steps / preset.steps) if args.steps else preset.epochs
                ours, theirs = [], []
                for seed in args.seeds:
                    config = load(f"{algorithm}/{body}", [f"epochs={epochs}", f"seed={seed}", "eval_interval=0",
                                                          f"eval_episodes={args.episodes}", "plot=none",
                                                          f"threads={args.threads}"])
                    ours.append(arise_run(config, Path(root)))
                    theirs.append(peer_run(config, args.episodes))
                    print(f"{algorithm} {body} seed {seed} ({config.total_steps} steps): arise {ours[-1][0]:.0f} "
                          f"steps/s, return {ours[-1][1]:.1f}; peer {theirs[-1][0]:.0f} steps/s, return "
                          f"{theirs[-1][1]:.1f}", flush=True)
                rows.append((algorithm, body, preset.total_steps if not args.steps else epochs * preset.steps,
                             ours, theirs))
    peer_name = {"ppo": "SB3 PPO", "trpo": "sb3-contrib TRPO"}
    print(f"\n{'algorithm':9} {'body':17} {'steps':>9} {'arise sps':>9} {'peer sps':>8} {'ratio':>5}  "
          f"{'arise return [95% CI]':>28}  {'peer return [95% CI]':>28}  peer")
    for algorithm, body, steps, ours, theirs in rows:
        ours_sps, theirs_sps = float(np.median([o[0] for o in ours])), float(np.median([t[0] for t in theirs]))
        print(f"{algorithm:9} {body:17} {steps:9d} {ours_sps:9.0f} {theirs_sps:8.0f} {ours_sps / theirs_sps:5.2f}  "
              f"{interval([o[1] for o in ours]):>28}  {interval([t[1] for t in theirs]):>28}  {peer_name[algorithm]}")
    print(f"\nseeds {args.seeds}, {args.episodes} evaluation episodes each, torch threads {args.threads}; steps/s: the "
          "median over seeds")


if __name__ == "__main__":
    main()
