"""TQC: the truncated pool of target quantiles, the quantile Huber loss against its plain autograd form, bf16 in the
updates only, exact resume, and learning Pendulum."""

import numpy as np
import pytest
import torch

from arise.algos.tqc import TQC, quantile_huber_loss, truncated_atoms
from arise.config import load, validate
from arise.errors import ConfigError
from arise.replay import Batch
from arise.training.run import train
from tests.resumption import whole_and_split

OBS, ACT = 3, 1
SMALL = {"algorithm": "tqc", "actor_layers": [16, 16], "critic_layers": [16, 16], "batch_size": 8, "n_quantiles": 5,
         "top_quantiles_to_drop": 1, "actor_batch_norm": False, "critic_batch_norm": False}


def random_batch(size: int, seed: int, terminated: list[float] | None = None) -> Batch:
    rng = np.random.default_rng(seed)
    f32 = np.float32
    return Batch(rng.normal(size=(size, OBS)).astype(f32), rng.uniform(-1, 1, (size, ACT)).astype(f32),
                 rng.normal(size=size).astype(f32), rng.normal(size=(size, OBS)).astype(f32),
                 np.array(terminated if terminated is not None else [0] * size, f32), np.zeros(size, f32))


def test_the_pooled_targets_lose_their_highest_n_critics_times_d() -> None:
    # 2 critics of 3 quantiles, 1 dropped a critic: the 4 lowest of the 6 pooled, sorted
    next_quantiles = torch.tensor([[[1.0, 5.0, 9.0]], [[2.0, 3.0, 8.0]]])  # [N=2, B=1, M=3]
    assert truncated_atoms(next_quantiles, 1).tolist() == [[1.0, 2.0, 3.0, 5.0]]
    assert truncated_atoms(next_quantiles, 0).tolist() == [[1.0, 2.0, 3.0, 5.0, 8.0, 9.0]]


def test_the_quantile_huber_loss_and_its_gradient_are_the_formulas() -> None:
    torch.manual_seed(0)
    quantiles = torch.randn(2, 8, 5, requires_grad=True)
    targets, weights = torch.randn(8, 8) * 2, torch.rand(8)
    fractions = (torch.arange(5) + 0.5) / 5
    for w in (None, weights):
        delta = targets[None, :, None, :] - quantiles[..., None]  # [N, B, M, K]
        huber = torch.where(delta.abs() <= 1, 0.5 * delta.square(), delta.abs() - 0.5)  # kappa 1
        terms = ((fractions[:, None] - (delta.detach() < 0).float()).abs() * huber).mean(dim=(2, 3)).mean(0)
        expected = terms.mean() if w is None else (w * terms).mean()
        loss = quantile_huber_loss(quantiles, targets, w)
        torch.testing.assert_close(loss, expected)
        torch.testing.assert_close(torch.autograd.grad(loss, quantiles)[0],
                                   torch.autograd.grad(expected, quantiles)[0])


def test_one_update_is_the_papers_steps_written_out_with_torchs_adam() -> None:
    import copy

    config = validate({**SMALL, "gamma": 0.9, "tau": 0.1, "initial_alpha": 0.5})
    agent = TQC(config, OBS, ACT, seed=0)
    actor, critic, target = (copy.deepcopy(net) for net in (agent.actor, agent.critic, agent.critic_target))
    log_alpha = agent.log_alpha.detach().clone().requires_grad_(True)
    batch = random_batch(8, 5, terminated=[1, 0, 0, 0, 0, 0, 1, 0])
    obs, actions, rewards, next_obs, terminated = (torch.from_numpy(x) for x in batch[:5])
    torch.manual_seed(5)
    agent.update(batch)

    torch.manual_seed(5)  # the same draws, in the same order: a' first, then a~
    alpha = log_alpha.detach().exp()
    with torch.no_grad():
        next_action, next_log_prob = actor.sample(next_obs)
        pooled = target(next_obs, next_action).permute(1, 0, 2).reshape(8, -1).sort(dim=1).values[:, :2 * (5 - 1)]
        y = rewards[:, None] + 0.9 * (1 - terminated[:, None]) * (pooled - alpha * next_log_prob[:, None])
    action, log_prob = actor.sample(obs)
    delta = y[None, :, None, :] - critic(obs, actions)[..., None]
    fractions = ((torch.arange(5) + 0.5) / 5)[:, None]
    huber = torch.where(delta.abs() <= 1, 0.5 * delta.square(), delta.abs() - 0.5)
    c = config

    def critic_loss() -> torch.Tensor:
        return ((fractions - (delta.detach() < 0).float()).abs() * huber).mean()

    def actor_loss() -> torch.Tensor:  # reads the critics after their step
        return (alpha * log_prob - critic(obs, action).mean(dim=(0, 2))).mean()

    for net, lr, loss in ((critic, c.critic_learning_rate, critic_loss), (actor, c.actor_learning_rate, actor_loss)):
        optimizer = torch.optim.Adam(net.parameters(), lr)
        optimizer.zero_grad()
        loss().backward()
        optimizer.step()
    alpha_step = torch.optim.Adam([log_alpha], c.alpha_learning_rate)
    (-(log_alpha * (log_prob.detach() - float(ACT))).mean()).backward()  # target entropy -dim(A)
    alpha_step.step()
    with torch.no_grad():
        for theta_target, theta in zip(target.parameters(), critic.parameters(), strict=True):
            theta_target.lerp_(theta, 0.1)
    for mine, reference in ((agent.actor, actor), (agent.critic, critic), (agent.critic_target, target)):
        for a, b in zip(mine.parameters(), reference.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    torch.testing.assert_close(agent.log_alpha, log_alpha, rtol=0, atol=1e-7)


def test_a_fall_leaves_the_reward_alone_in_every_target_atom() -> None:
    agent = TQC(validate(SMALL), OBS, ACT, seed=0)
    b = random_batch(4, 1, terminated=[1, 0, 0, 0])
    targets = agent.td_target(*(torch.from_numpy(x) for x in (b.rewards, b.next_obs, b.terminated)))
    assert targets.shape == (4, 2 * (5 - 1))
    assert torch.all(targets[0] == float(b.rewards[0])) and not torch.all(targets[1] == float(b.rewards[1]))


def test_bf16_rounds_the_hidden_products_in_updates_only_and_too_many_dropped_quantiles_are_refused() -> None:
    fp32, bf16 = (TQC(validate({**SMALL, "precision": p}), OBS, ACT, seed=0) for p in ("fp32", "bf16"))
    batch = random_batch(8, 2)
    torch.manual_seed(3)
    exact = fp32.update(batch)
    torch.manual_seed(3)
    rounded = bf16.update(batch)
    assert rounded["critic_loss"] != exact["critic_loss"]
    assert rounded["critic_loss"] == pytest.approx(exact["critic_loss"], rel=0.01)
    assert not any(layer.in_bf16 for layer in bf16.bf16_layers)
    assert len(bf16.bf16_layers) == 2 + 2 * 2 * 2  # the actor's hidden layers, the critics' and their targets'
    with pytest.raises(ConfigError, match="top_quantiles_to_drop \\(5\\) leaves none of a critic's 5 quantiles"):
        validate({**SMALL, "top_quantiles_to_drop": 5})


def test_a_resumed_tqc_run_equals_an_uninterrupted_one(tmp_path) -> None:
    values = {**SMALL, "env": "pendulum", "steps": 100, "warm_up": 150, "random_warm_up": True, "batch_size": 32,
              "eval_interval": 2, "eval_episodes": 1, "plot": "none", "seed": 4, "save_buffer": True}
    *_, whole, split = whole_and_split({**values, "checkpoint_interval": 5}, tmp_path, epochs=5, split_at=3)
    for key in ("rollout/epoch_reward", "train/critic_loss", "train/actor_loss", "train/alpha"):
        np.testing.assert_array_equal(split[key], whole[key], err_msg=key)


@pytest.mark.slow
def test_tqc_solves_pendulum_within_6k_steps(tmp_path) -> None:
    config = load("tqc/pendulum", ["plot=none", "seed=0", "epochs=40"])
    result = train(config, tmp_path, "tqc")
    solved_at = next((step for step, e in result.evaluations if e.mean >= -200.0), None)
    assert solved_at is not None and solved_at <= 6_000, [round(e.mean) for _, e in result.evaluations]
    assert result.evaluations[-1][1].mean >= -200.0
