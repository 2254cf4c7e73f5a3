"""The hand-derived backward passes agree with autograd."""

import numpy as np
import pytest
import torch

from arise.algos.ddpg import DDPG
from arise.config import validate
from arise.flat import flatten_parameters
from arise.nets import DeterministicActor, LateActionCritic, is_plain

from .test_ddpg import ACT, OBS, random_batch


def test_actor_backward_matches_autograd() -> None:
    actor = DeterministicActor(OBS, ACT, [7, 6, 5], batch_norm=False, dropout=0.0, generator=torch.Generator())
    flatten_parameters(actor)
    obs, upstream = torch.randn(9, OBS), torch.randn(9, ACT)
    action, trace = actor.forward_traced(obs)
    torch.testing.assert_close(action, actor(obs))
    expected = torch.autograd.grad((actor(obs) * upstream).sum(), list(actor.parameters()))
    for ours, theirs in zip(actor.backward_traced(trace, upstream), expected, strict=True):
        torch.testing.assert_close(ours, theirs)


def test_critic_backward_matches_autograd() -> None:
    critic = LateActionCritic(OBS, ACT, [8, 7, 6], batch_norm=False, dropout=0.0)
    obs, action, upstream = torch.randn(9, OBS), torch.randn(9, ACT, requires_grad=True), torch.randn(9)
    q, trace = critic.forward_traced(obs, action.detach())
    torch.testing.assert_close(q, critic(obs, action))
    *expected, expected_action = torch.autograd.grad((critic(obs, action) * upstream).sum(),
                                                     [*critic.parameters(), action])
    grad_action, grads = critic.backward_traced(trace, upstream)
    torch.testing.assert_close(grad_action, expected_action)
    for ours, theirs in zip(grads, expected, strict=True):
        torch.testing.assert_close(ours, theirs)
    only_action, none = critic.backward_traced(trace, upstream, weight_grads=False)
    torch.testing.assert_close(only_action, expected_action)
    assert none == []


def test_batch_norm_and_dropout_networks_are_not_plain() -> None:
    assert is_plain(DeterministicActor(OBS, ACT, [4, 4], batch_norm=False, dropout=0.0))
    assert not is_plain(DeterministicActor(OBS, ACT, [4, 4], batch_norm=True, dropout=0.0))
    assert not is_plain(LateActionCritic(OBS, ACT, [4, 4], batch_norm=False, dropout=0.1))


@pytest.mark.parametrize("action_range", [None, 2.0])
def test_hand_update_equals_autograd_update(action_range) -> None:
    values = {"actor_layers": [16, 12], "critic_layers": [16, 12], "actor_batch_norm": False,
              "critic_batch_norm": False, "critic_weight_decay": 0.01, "action_range": action_range}
    by_hand, by_autograd = (DDPG(validate(values), OBS, ACT, seed=0) for _ in range(2))
    by_autograd._plain = False
    assert by_hand._plain
    for seed in range(5):
        stats_hand, stats_auto = by_hand.update(random_batch(32, seed)), by_autograd.update(random_batch(32, seed))
        assert stats_hand == pytest.approx(stats_auto, rel=1e-4, abs=1e-6)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        torch.testing.assert_close(getattr(by_hand, net).flat_parameters, getattr(by_autograd, net).flat_parameters,
                                   rtol=1e-4, atol=1e-6)
    obs = np.zeros(OBS, np.float32)
    np.testing.assert_allclose(by_hand.act(obs, False), by_autograd.act(obs, False), rtol=1e-4, atol=1e-6)


def test_hand_update_equals_autograd_update_with_importance_weights() -> None:
    values = {"actor_layers": [16, 12], "critic_layers": [16, 12], "actor_batch_norm": False,
              "critic_batch_norm": False}
    by_hand, by_autograd = (DDPG(validate(values), OBS, ACT, seed=0) for _ in range(2))
    by_autograd._plain = False
    weights = np.random.default_rng(0).uniform(0.1, 1.0, 32).astype(np.float32)
    for seed in range(3):
        batch = random_batch(32, seed)._replace(weights=weights)
        assert by_hand.update(batch) == pytest.approx(by_autograd.update(batch), rel=1e-4, abs=1e-6)
    np.testing.assert_allclose(by_hand.td_errors, by_autograd.td_errors, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(by_hand.critic.flat_parameters, by_autograd.critic.flat_parameters,
                               rtol=1e-4, atol=1e-6)
