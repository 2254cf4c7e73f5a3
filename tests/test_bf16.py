"""bfloat16 hidden layers (precision: bf16): close to float32, float32 where it matters, never stale."""

import torch

from arise.bf16 import low_precision
from arise.nets import QCritic, SquashedGaussianActor, flat_adam


def critic_and_batch(seed: int = 0) -> tuple[QCritic, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    critic = QCritic(24, 6, [64, 64], generator)
    return critic, torch.randn(128, 24, generator=generator), torch.rand(128, 6, generator=generator) * 2 - 1


def test_bf16_outputs_and_gradients_are_close_to_float32() -> None:
    critic, obs, action = critic_and_batch()
    flat_adam(critic, 1e-3)
    action.requires_grad_(True)
    results = {}
    for low in (False, True):
        with low_precision(low):
            q = critic(obs, action)
            loss = (q - 1.0).square().mean()
            grads = torch.autograd.grad(loss, [*critic.parameters(), action])
        assert q.dtype == torch.float32 and all(g.dtype == torch.float32 for g in grads)  # the head is float32
        results[low] = (q, grads)
    (q32, grads32), (q16, grads16) = results[False], results[True]
    assert not torch.equal(q32, q16)  # it really ran in bfloat16
    torch.testing.assert_close(q16, q32, rtol=0.02, atol=0.01)
    for g16, g32 in zip(grads16, grads32, strict=True):
        cosine = torch.nn.functional.cosine_similarity(g16.flatten(), g32.flatten(), dim=0)
        assert cosine > 0.995, cosine  # bfloat16 keeps 8 significant bits


def test_bf16_weights_follow_every_optimiser_step_and_load() -> None:
    critic, obs, action = critic_and_batch()
    optimizer = flat_adam(critic, 1e-2)
    for _ in range(3):  # a stale bfloat16 copy would keep answering with the first weights
        with low_precision(True):
            q16 = critic(obs, action)
            optimizer.step((q16 - 5.0).square().mean())
            after = critic(obs, action)
        torch.testing.assert_close(after, critic(obs, action), rtol=0.02, atol=0.02)
        assert not torch.allclose(after, q16, atol=1e-3)
    other, _, _ = critic_and_batch(seed=1)
    critic.load_state_dict(other.state_dict())
    with low_precision(True):
        torch.testing.assert_close(critic(obs, action), other(obs, action), rtol=0.02, atol=0.02)


def test_outside_low_precision_layers_are_plain_float32() -> None:
    actor = SquashedGaussianActor(24, 6, [64, 64], torch.Generator().manual_seed(0))
    flat_adam(actor, 1e-3)
    obs = torch.randn(5, 24)
    mean, _ = actor(obs)
    features = obs
    for layer in actor.body:
        features = torch.nn.functional.linear(features, layer.weight, layer.bias) if hasattr(layer, "weight") \
            else layer(features)
    assert torch.equal(mean, torch.nn.functional.linear(features, actor.mean.weight, actor.mean.bias))
