"""PPO's and TRPO's pieces by hand: GAE, the Gaussian's formulas, the clipped surrogate, the conjugate-gradient solve,
the KL line search, and one update of each on a real rollout."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from arise.algos import make_algorithm
from arise.algos.onpolicy import Rollout, gae, gaussian_entropy, gaussian_kl, gaussian_log_prob
from arise.algos.ppo import clipped_surrogate_loss
from arise.algos.trpo import conjugate_gradient, line_search
from arise.config import validate
from arise.training.rollouts import OnPolicyTrainer


def test_gae_bootstraps_a_truncation_and_not_a_termination() -> None:
    # 4 steps of one env: step 1 ends at a time limit (its final state's value is 10), step 3 by a fall
    rewards, values = torch.tensor([[1.0], [2.0], [3.0], [4.0]]), torch.tensor([[0.5], [1.0], [1.5], [2.0]])
    next_values = torch.tensor([[1.0], [10.0], [2.0], [99.0]])  # V(s_{t+1}); a fall's is never read
    terminated = torch.tensor([[False], [False], [False], [True]])
    ended = torch.tensor([[False], [True], [False], [True]])
    advantages = gae(rewards, values, next_values, terminated, ended, gamma=0.9, lam=0.8)
    # by hand: deltas 1 + .9 * 1 - .5 = 1.4, 2 + .9 * 10 - 1 = 10, 3 + .9 * 2 - 1.5 = 3.3, 4 - 2 = 2;
    # A3 = 2, A2 = 3.3 + .72 * 2 = 4.74, A1 = 10 (its episode ended: nothing carries back), A0 = 1.4 + .72 * 10
    assert advantages.squeeze(1).tolist() == pytest.approx([8.6, 10.0, 4.74, 2.0])


def test_gae_keeps_envs_apart() -> None:
    rewards = torch.tensor([[1.0, 0.0], [1.0, 5.0]])
    zeros, no = torch.zeros(2, 2), torch.zeros(2, 2, dtype=torch.bool)
    advantages = gae(rewards, zeros, zeros, no, no, gamma=0.5, lam=1.0)
    assert advantages.flatten().tolist() == pytest.approx([1.5, 2.5, 1.0, 5.0])


def test_gaussian_formulas_match_torch_distributions() -> None:
    generator = torch.Generator().manual_seed(0)
    mean, mean_old = torch.randn(5, 3, generator=generator), torch.randn(5, 3, generator=generator)
    log_std, log_std_old = torch.randn(3, generator=generator), torch.randn(3, generator=generator)
    actions = torch.randn(5, 3, generator=generator)
    new, old = torch.distributions.Normal(mean, log_std.exp()), torch.distributions.Normal(mean_old, log_std_old.exp())
    assert torch.allclose(gaussian_log_prob(mean, log_std, actions), new.log_prob(actions).sum(-1), atol=1e-5)
    assert torch.allclose(gaussian_entropy(log_std), new.entropy()[0].sum(), atol=1e-5)
    assert torch.allclose(gaussian_kl(mean_old, log_std_old, mean, log_std),
                          torch.distributions.kl_divergence(old, new).sum(-1), atol=1e-5)


def test_the_clipped_surrogate_by_hand() -> None:
    ratio = torch.tensor([0.5, 1.0, 1.5, 1.5], requires_grad=True)
    advantages = torch.tensor([1.0, -1.0, 1.0, -1.0])
    loss = clipped_surrogate_loss(ratio, advantages, clip_range=0.2)
    # min(r A, clip(r) A): min(.5, .8) = .5, -1, min(1.5, 1.2) = 1.2, min(-1.5, -1.2) = -1.5; mean -0.2, negated
    assert float(loss.detach()) == pytest.approx(0.2)
    loss.backward()
    # the clipped term is flat: no gradient where it is the smaller (the third), -A/4 elsewhere
    assert ratio.grad.tolist() == pytest.approx([-0.25, 0.25, 0.0, 0.25])


def test_conjugate_gradient_solves_a_positive_definite_system() -> None:
    generator = torch.Generator().manual_seed(3)
    m = torch.randn(12, 12, generator=generator, dtype=torch.float64)
    a = m @ m.T + 0.5 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, generator=generator, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iterations=40)
    assert torch.allclose(x, torch.linalg.solve(a, b), atol=1e-8)
    few = conjugate_gradient(lambda v: a @ v, b, iterations=3)  # a few iterations: nearer than no step at all
    assert torch.linalg.norm(a @ few - b) < torch.linalg.norm(b)


def quadratic_kl(theta: torch.Tensor) -> tuple[float, float]:
    """A surrogate rising along (1, 1) and a KL growing as |theta|^2 / 2 around 0."""
    return float(theta.sum()), float(0.5 * theta @ theta)


def test_the_line_search_takes_the_full_step_inside_the_region() -> None:
    full = torch.tensor([0.1, 0.1])  # KL 0.01
    theta, fraction = line_search(quadratic_kl, torch.zeros(2), full, 0.0, max_kl=0.02, shrink=0.5, steps=10)
    assert fraction == 1.0 and torch.equal(theta, full)


def test_the_line_search_shrinks_a_step_that_breaks_the_kl_bound() -> None:
    full, max_kl, shrink = torch.tensor([0.4, 0.4]), 0.01, 0.8  # the full step's KL is 0.16
    theta, fraction = line_search(quadratic_kl, torch.zeros(2), full, 0.0, max_kl, shrink, steps=20)
    assert quadratic_kl(theta)[1] <= max_kl < quadratic_kl(full * fraction / shrink)[1]  # the longest that fits
    assert fraction == pytest.approx(shrink ** 7) and torch.allclose(theta, fraction * full)  # 0.16 x 0.8^14 < 0.01


def test_the_line_search_gives_up_where_the_surrogate_never_improves() -> None:
    assert line_search(quadratic_kl, torch.zeros(2), torch.tensor([-0.1, -0.1]), 0.0, 0.02, 0.5, 10) is None
    assert line_search(quadratic_kl, torch.zeros(2), torch.tensor([4.0, 4.0]), 0.0, 0.01, 0.5, 3) is None  # too few


ROLLOUT = {"env": "pendulum", "steps": 400, "n_envs": 2, "actor_layers": [16, 16], "critic_layers": [16, 16],
           "plot": "none", "seed": 5, "threads": 1}


def collected(tmp_path, values: dict) -> tuple[OnPolicyTrainer, object]:
    """A rollout of real envs, as the loop collects it (logs to tmp_path)."""
    from arise.training.rundir import RunLogs

    trainer = OnPolicyTrainer(validate({**ROLLOUT, **values}), tmp_path)
    trainer._start()
    trainer.logs = RunLogs(tmp_path, trainer.config, trainer.probe, None)
    try:
        return trainer, trainer._collect()[0]
    finally:
        trainer.logs.close()
        trainer.env.close()


def test_a_rollout_bootstraps_the_time_limit_from_the_final_state(tmp_path) -> None:
    """Pendulum's episodes end only at its 200-step limit: step 199 of each env bootstraps from V(final state),
    which an env of its own reaches again from the same seed and the rollout's (clipped) actions."""
    from arise.envs.registry import make_env

    trainer, rollout = collected(tmp_path, {"algorithm": "ppo", "gamma": 0.9, "gae_lambda": 0.7})
    for index in range(2):
        env = make_env("pendulum")
        env.reset(seed=ROLLOUT["seed"] + index)
        rewards = []
        for action in rollout.actions.reshape(200, 2, 1)[:, index].clamp(-1, 1).numpy():
            final, reward, terminated, truncated, _ = env.step(action)
            rewards.append(reward)
        env.close()
        assert truncated and not terminated
        last = 199 * 2 + index  # rollouts are flattened step-major
        advantage, values = rollout.advantages, rollout.values
        bootstrap = rewards[-1] + 0.9 * float(trainer.agent.values(final[None])[0]) - float(values[last])
        assert float(advantage[last]) == pytest.approx(bootstrap, rel=1e-5)
        # the step before bootstraps from the last state and carries its advantage back (gamma * lambda)
        before = rewards[-2] + 0.9 * float(values[last]) - float(values[last - 2]) + 0.9 * 0.7 * float(advantage[last])
        assert float(advantage[last - 2]) == pytest.approx(before, rel=1e-5)
    assert torch.allclose(rollout.returns, rollout.advantages + rollout.values)


@pytest.mark.parametrize("algorithm", ["ppo", "trpo"])
def test_one_update_on_a_real_rollout(tmp_path, algorithm: str) -> None:
    trainer, rollout = collected(tmp_path, {"algorithm": algorithm, "obs_normalization": True, "max_kl": 0.005})
    agent = trainer.agent
    policy_before = agent.nets.policy.flat_parameters.clone()
    with torch.no_grad():
        mean_old, log_std_old = (part.clone() for part in agent.nets.policy(rollout.obs))  # the update writes log_std
    stats = agent.update(rollout)
    assert all(math.isfinite(value) for value in stats.values()), stats
    assert not torch.equal(agent.nets.policy.flat_parameters, policy_before)  # it learnt
    with torch.no_grad():
        kl = float(gaussian_kl(mean_old, log_std_old, *agent.nets.policy(rollout.obs)).mean())
    if algorithm == "trpo":  # the step honours the trust region
        assert stats["line_search_success"] == 1.0 and kl <= 0.005
        assert stats["kl_divergence"] == pytest.approx(kl, rel=1e-4)
    else:
        assert 0 <= stats["clip_fraction"] < 1 and stats["approx_kl"] > 0 and 0 < kl < 0.05


def test_acting_clips_the_mean_to_the_unit_box_and_exploration_samples() -> None:
    agent = make_algorithm(validate({"algorithm": "ppo", "actor_layers": [8], "critic_layers": [8],
                                     "log_std_init": 1.0}), 3, 2, seed=0)
    obs = np.ones(3)
    assert np.array_equal(agent.act(obs, explore=False), agent.act(obs, explore=False))
    samples = np.stack([agent.act(obs, explore=True) for _ in range(200)])
    assert samples.min() == -1.0 and samples.max() == 1.0 and len(np.unique(samples[:, 0])) > 20


def random_rollout(agent: object, size: int, seed: int) -> Rollout:
    generator = torch.Generator().manual_seed(seed)
    sample = agent.explore(torch.randn(size, agent.obs_dim, generator=generator).numpy())
    return Rollout(*map(torch.from_numpy, sample),
                   torch.randn(size, generator=generator), torch.randn(size, generator=generator))


@pytest.mark.parametrize("values", [{}, {"activation": "relu", "ent_coef": 0.01,
                                         "max_grad_norm": 0.01, "log_std_init": -1.0}])
def test_ppos_step_by_hand_is_the_reference(values: dict) -> None:
    """Three steps each way from the same start (the later ones off the rollout's policy: ratios leave the clip)."""
    config = validate({"algorithm": "ppo", "actor_layers": [16, 8], "critic_layers": [12, 8], "clip_range": 0.1,
                       "actor_learning_rate": 3e-2, "critic_learning_rate": 1e-2, **values})
    by_hand, reference = (make_algorithm(config, 5, 3, seed=1) for _ in range(2))
    reference.fast = None
    batch = random_rollout(by_hand, 48, seed=2)
    for _ in range(3):
        ours, theirs = by_hand.step(batch), reference.step(batch)
        assert torch.allclose(ours, theirs, rtol=1e-4, atol=1e-6), (ours, theirs)
    assert 0 < float(ours[-1]) < 1  # some ratios clipped
    for net in ("policy", "value"):
        assert torch.allclose(getattr(by_hand.nets, net).flat_parameters, getattr(reference.nets, net).flat_parameters,
                              rtol=1e-4, atol=1e-6), net


def test_trpos_value_step_by_hand_is_the_reference() -> None:
    config = validate({"algorithm": "trpo", "actor_layers": [8], "critic_layers": [16, 16], "activation": "relu",
                       "critic_learning_rate": 1e-2})
    by_hand, reference = (make_algorithm(config, 4, 2, seed=3) for _ in range(2))
    reference.fast = None
    batch = random_rollout(by_hand, 32, seed=4)
    for _ in range(3):
        assert float(by_hand.fast.step(batch.obs, batch.returns)) == pytest.approx(
            float(reference.reference_value_step(batch.obs, batch.returns)), rel=1e-5)
    assert torch.allclose(by_hand.nets.value.flat_parameters, reference.nets.value.flat_parameters, atol=1e-6)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_trpos_fisher_vector_product_by_hand_is_autograds_hessian_of_the_kl(activation: str) -> None:
    """At the rollout's policy, as the conjugate gradient uses it, on a policy with log_std away from 0."""
    from arise.algos.onpolicy import gaussian_kl

    config = validate({"algorithm": "trpo", "actor_layers": [16, 8], "activation": activation, "log_std_init": -0.7,
                       "cg_damping": 0.05})
    agent = make_algorithm(config, 5, 3, seed=5)
    batch = random_rollout(agent, 64, seed=6)
    policy = agent.nets.policy
    with torch.no_grad():
        mean_old, log_std_old = (part.clone() for part in policy(batch.obs))
    mean, log_std = policy(batch.obs)
    reference = agent.reference_fisher(gaussian_kl(mean_old, log_std_old, mean, log_std).mean())
    by_hand = agent._fisher_by_hand(batch.obs)
    generator = torch.Generator().manual_seed(7)
    for _ in range(3):
        v = torch.randn(policy.flat_parameters.numel(), generator=generator)
        expected = reference(v)
        assert torch.allclose(by_hand(v), expected, rtol=1e-4, atol=1e-6 * float(expected.abs().max()))


class NaNAtThirdStep(gym.Env):
    """A pure-logic stand-in for a simulator that emits NaN (as Roboschool did): observations count the steps."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.steps = 0
        return np.zeros(1), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.steps += 1
        return np.array([np.nan if self.steps == 3 else float(self.steps)]), 1.0, False, False, {}


def test_a_non_finite_step_ends_its_episode_at_the_last_finite_state() -> None:
    from arise.training.vector_envs import EpisodeRecorder

    env = EpisodeRecorder(NaNAtThirdStep(), index=0)
    env.reset(seed=0)
    results = [env.step(np.zeros(1, np.float32)) for _ in range(3)]
    obs, reward, terminated, truncated, _ = results[-1]
    assert obs.tolist() == [2.0] and reward == 0.0 and truncated and not terminated  # bootstrapped as a time limit
    assert env.take_finished() == [{"episode_reward": 2.0, "episode_length": 3, "fell": 0.0, "nonfinite": 1}]
