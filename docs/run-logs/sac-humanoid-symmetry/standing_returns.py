"""Each evaluation episode's return, and the mean of those that stood their 1,000 steps: run-log for symmetry_loss.

python docs/run-logs/sac-humanoid-symmetry/standing_returns.py POLICY... [--episodes N]

POLICY: a checkpoint, run directory or policy file. Plays the episodes a training evaluation plays (the run's seed),
so a policy kept at step N (checkpoints/policies/step-N.pt) reproduces that evaluation's mean.
"""

import argparse

from arise import runtime
from arise.envs import make_env
from arise.evaluate import evaluate, load_agent


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("policies", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    runtime.configure(1)
    for name in args.policies:
        config, agent = load_agent(name)
        episodes = evaluate(agent, make_env(config.env), args.episodes, config.seed).episodes
        stood = [episode.reward for episode in episodes if not episode.terminated]
        mean_stood = f"{sum(stood) / len(stood):.1f}" if stood else "none"
        print(f"{name}: {[round(episode.reward) for episode in episodes]}; {len(stood)} stood, their mean {mean_stood}")


if __name__ == "__main__":
    main()
