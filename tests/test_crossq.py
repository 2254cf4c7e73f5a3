"""CrossQ: batch renormalisation as Ioffe 2017 writes it, the joined pass, delayed actor steps, exact resume, and
learning Pendulum."""

import numpy as np
import pytest
import torch

from arise.algos.crossq import CrossQ
from arise.algos.nets import BatchRenorm
from arise.config import load, validate
from arise.replay import Batch
from arise.training.run import train
from tests.resumption import whole_and_split

OBS, ACT = 3, 1
SMALL = {"algorithm": "crossq", "actor_layers": [16, 16], "critic_layers": [16, 16], "batch_size": 8,
         "policy_delay": 2, "actor_batch_norm": False, "critic_batch_norm": False}


def random_batch(size: int, seed: int) -> Batch:
    rng = np.random.default_rng(seed)
    f32 = np.float32
    return Batch(rng.normal(size=(size, OBS)).astype(f32), rng.uniform(-1, 1, (size, ACT)).astype(f32),
                 rng.normal(size=size).astype(f32), rng.normal(size=(size, OBS)).astype(f32) + 3.0,
                 np.zeros(size, f32), np.zeros(size, f32))


def test_batch_renorm_is_batch_norm_in_its_warm_up_then_corrects_towards_the_running_statistics() -> None:
    torch.manual_seed(0)
    layer = BatchRenorm(4, warm_up=1)
    x = torch.randn(32, 4) * 3 + 30
    mean, var = x.mean(0), x.var(0)
    torch.testing.assert_close(layer(x), (x - mean) / (var + 1e-3).sqrt())  # warm-up: the batch's statistics
    torch.testing.assert_close(layer.running_mean, 0.01 * mean)
    torch.testing.assert_close(layer.running_var, 0.99 + 0.01 * var)
    layer(x)  # the second pass, still within warm_up (passes > warm_up corrects)
    running_mean, running_std = layer.running_mean.clone(), (layer.running_var + 1e-3).sqrt()
    y = x.clone().requires_grad_(True)
    out = layer(y)
    std = (var + 1e-3).sqrt()
    r, d = (std / running_std).clamp(1 / 3, 3), ((mean - running_mean) / running_std).clamp(-5, 5)
    torch.testing.assert_close(out, (x - mean) / std * r + d)
    assert float(d.abs().max()) == 5.0  # the batch far from the running mean: d held at its bound
    out.sum().backward()  # r and d are constants: the gradient is batch norm's own, scaled by r
    assert torch.isfinite(y.grad).all()
    layer.eval()
    torch.testing.assert_close(layer(x), (x - layer.running_mean) / (layer.running_var + 1e-3).sqrt())


def reference_renorm(layer: BatchRenorm, x: torch.Tensor, corrected: bool, running: bool) -> torch.Tensor:
    """Ioffe's batch renormalisation step by step, on `layer`'s statistics as they stand (not moved)."""
    running_std = (layer.running_var + 1e-3).sqrt()
    if running:
        return (x - layer.running_mean) / running_std * layer.scale + layer.shift
    mean, std = x.mean(0), (x.var(0) + 1e-3).sqrt()
    normalised = (x - mean) / std
    if corrected:
        r = (std / running_std).detach().clamp(1 / 3, 3)
        d = ((mean - layer.running_mean) / running_std).detach().clamp(-5, 5)
        normalised = normalised * r + d
    return normalised * layer.scale + layer.shift


@pytest.mark.parametrize("mode", ["warm-up", "corrected", "running"])
def test_batch_renorm_with_a_learnt_scale_and_shift_matches_the_step_by_step_form_and_its_gradients(mode) -> None:
    torch.manual_seed(1)
    layer = BatchRenorm(6, warm_up=0 if mode == "corrected" else 10)
    with torch.no_grad():
        layer.scale.uniform_(0.5, 2.0)
        layer.shift.normal_()
        layer.running_mean.normal_()
        layer.running_var.uniform_(0.5, 4.0)
        layer.passes.fill_(1)
    layer.train(mode != "running")
    x = torch.randn(64, 6) * 2 + 1
    outputs, gradients, before = [], [], {key: value.clone() for key, value in layer.state_dict().items()}
    for form in ("reference", "layer"):  # the layer's pass moves its running statistics: the reference's first
        for parameter in layer.parameters():
            parameter.grad = None
        y = x.clone().requires_grad_(True)
        out = layer(y) if form == "layer" else reference_renorm(layer, y, mode == "corrected", mode == "running")
        (out * torch.linspace(-1, 1, 6)).square().sum().backward()
        outputs.append(out.detach())
        gradients.append([y.grad, layer.scale.grad.clone(), layer.shift.grad.clone()])
    assert all(torch.equal(value, layer.state_dict()[key]) for key, value in before.items()) == (mode == "running")
    torch.testing.assert_close(outputs[0], outputs[1])
    for got, expected in zip(*gradients, strict=True):
        torch.testing.assert_close(got, expected)


def test_the_critics_normalise_the_joined_batch_of_now_and_next() -> None:
    agent = CrossQ(validate(SMALL), OBS, ACT, seed=0)
    batch = random_batch(8, 1)  # next states 3 higher than the states
    agent.update(batch)
    first = agent.critic.q1.body[0]  # the BatchRenorm on the critic's input [s, a]
    joined = np.concatenate([batch.obs, batch.next_obs]).mean(0)
    np.testing.assert_allclose(first.running_mean[:OBS].numpy(), 0.01 * joined, rtol=1e-5)


def test_the_actor_steps_every_policy_delay_updates_and_acting_moves_no_statistics() -> None:
    agent = CrossQ(validate(SMALL), OBS, ACT, seed=0)
    actor = agent.actor.flat_parameters.clone()
    first = agent.update(random_batch(8, 2))
    assert torch.equal(agent.actor.flat_parameters, actor) and "actor_loss" not in first
    second = agent.update(random_batch(8, 3))
    assert not torch.equal(agent.actor.flat_parameters, actor) and np.isfinite(second["actor_loss"])
    statistics = [b.clone() for b in agent.actor.buffers()]
    action = agent.act(np.ones(OBS, np.float32), explore=False)
    assert np.array_equal(action, agent.act(np.ones(OBS, np.float32), explore=False)) and abs(action[0]) < 1
    assert all(torch.equal(a, b) for a, b in zip(statistics, agent.actor.buffers(), strict=True))
    assert not agent.actor.training and not agent.critic.training  # on running statistics between updates


def test_a_resumed_crossq_run_equals_an_uninterrupted_one(tmp_path) -> None:
    values = {**SMALL, "env": "pendulum", "steps": 100, "warm_up": 150, "random_warm_up": True, "batch_size": 32,
              "policy_delay": 3, "eval_interval": 2, "eval_episodes": 1, "plot": "none", "seed": 4,
              "save_buffer": True}
    *_, whole, split = whole_and_split({**values, "checkpoint_interval": 5}, tmp_path, epochs=5, split_at=3)
    for key in ("rollout/epoch_reward", "train/critic_loss", "train/actor_loss", "train/alpha"):
        np.testing.assert_array_equal(split[key], whole[key], err_msg=key)
    evaluated = ~np.isnan(whole["eval/mean_return"])  # the split run's epoch 3 evaluated too, as its last
    np.testing.assert_array_equal(np.array(split["eval/mean_return"])[evaluated],
                                  np.array(whole["eval/mean_return"])[evaluated])


def test_bf16_rounds_the_hidden_products_of_updates_only_and_auto_takes_it_where_the_cpu_has_the_units() -> None:
    from arise import runtime
    from arise.training.build import resolve_precision

    fp32, bf16 = (CrossQ(validate({**SMALL, "precision": p}), OBS, ACT, seed=0) for p in ("fp32", "bf16"))
    obs = np.array([0.3, -0.2, 0.1], np.float32)
    np.testing.assert_array_equal(fp32.act(obs, explore=False), bf16.act(obs, explore=False))  # acting: float32
    batch = random_batch(8, 1)
    torch.manual_seed(3)  # the same next actions for both
    exact = fp32.update(batch)
    torch.manual_seed(3)
    rounded = bf16.update(batch)
    assert rounded["critic_loss"] != exact["critic_loss"]  # the products were rounded to bfloat16 ...
    assert rounded["critic_loss"] == pytest.approx(exact["critic_loss"], rel=0.01)  # ... and nothing else
    assert all(p.dtype == torch.float32 for p in bf16.critic.parameters())  # weights and their steps stay float32
    assert not any(layer.in_bf16 for layer in bf16.bf16_layers) and len(bf16.bf16_layers) == 2 + 2 * 2
    assert fp32.bf16_layers == []
    expected = "bf16" if runtime.cpu_has_bf16_products() else "fp32"
    assert resolve_precision(validate({**SMALL, "precision": "auto"})).precision == expected


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["fp32", "auto"])  # auto: bf16 on a CPU with the units, else fp32 again
def test_crossq_solves_pendulum_within_5k_steps(tmp_path, precision: str) -> None:
    config = load("crossq/pendulum", ["plot=none", "seed=0", "epochs=25", f"precision={precision}"])
    result = train(config, tmp_path, "crossq")
    solved_at = next((step for step, e in result.evaluations if e.mean >= -200.0), None)
    assert solved_at is not None and solved_at <= 5_000, [round(e.mean) for _, e in result.evaluations]
    assert result.evaluations[-1][1].mean >= -200.0
