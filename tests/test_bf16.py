"""precision: bf16: hidden layers of updates in bfloat16, close to float32, never stale; acting float32."""

import numpy as np
import pytest
import torch

from arise import runtime
from arise.algos.ddpg import DDPG
from arise.algos.nets import DeterministicActor, LateActionCritic, TwinQCritic
from arise.algos.sac import SAC
from arise.algos.td3 import TD3
from arise.config import read_json, validate
from arise.errors import ConfigError
from arise.fast.flat import flat_adam
from arise.fast.manual import twin_backward, twin_forward
from arise.fast.networks import actor_backward, actor_forward, critic_backward, critic_forward, twin_layers
from arise.training.loop import Trainer
from arise.training.run import resume, train

from .test_ddpg import ACT, OBS, random_batch
from .test_train import TINY


def critic_and_batch(seed: int = 0) -> tuple[TwinQCritic, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    critic = TwinQCritic(24, 6, [64, 64], generator)
    obs, action = torch.randn(128, 24, generator=generator), torch.rand(128, 6, generator=generator) * 2 - 1
    return critic, torch.cat([obs, action], dim=1)


def test_bf16_outputs_and_gradients_are_close_to_float32() -> None:
    critic, x = critic_and_batch()
    flat_adam(critic, 1e-3)
    results = {}
    for low in (False, True):
        q, trace = twin_forward(*twin_layers(critic, low), x)
        grad_x, grads = twin_backward(*twin_layers(critic, low), trace, (q - 1.0) / q.shape[1], weight_grads=True)
        assert q.dtype == torch.float32  # the head is float32
        results[low] = (q, [grad_x.float(), *(g.float() for g in grads)])
    (q32, grads32), (q16, grads16) = results[False], results[True]
    assert not torch.equal(q32, q16)  # it really ran in bfloat16
    torch.testing.assert_close(q16, q32, rtol=0.02, atol=0.01)
    for g16, g32 in zip(grads16, grads32, strict=True):
        cosine = torch.nn.functional.cosine_similarity(g16.flatten(), g32.flatten(), dim=0)
        assert cosine > 0.995, cosine  # bfloat16 keeps 8 significant bits


def ddpg_nets(seed: int = 0) -> tuple[DeterministicActor, LateActionCritic, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    actor = DeterministicActor(24, 6, [64, 48], True, 0.0, generator)
    critic = LateActionCritic(24, 6, [64, 48], True, 0.0, generator)
    for net in (actor, critic):
        flat_adam(net, 1e-3)
    obs, action = torch.randn(128, 24, generator=generator), torch.rand(128, 6, generator=generator) * 2 - 1
    return actor, critic, obs, action


def close_in_bf16(low: list[torch.Tensor], full: list[torch.Tensor], min_cosine: float = 0.99) -> None:
    for g16, g32 in zip(low, full, strict=True):
        cosine = torch.nn.functional.cosine_similarity(g16.float().flatten(), g32.flatten(), dim=0)
        assert cosine > min_cosine, (cosine, g32.shape)


@pytest.mark.parametrize("training", [True, False])
def test_ddpg_nets_with_batch_norm_in_bf16_are_close_to_float32(training: bool) -> None:
    results = {}
    for low in (False, True):  # each net afresh, so that both start from the same running statistics
        actor, critic, obs, action = ddpg_nets()
        # the critic alone, on given actions
        q, trace = critic_forward(critic, obs, action, training, low_precision=low)
        state_trace, joint_activations, _ = trace
        hidden_dtype = torch.bfloat16 if low else torch.float32
        assert [t.dtype for t in (*state_trace[0][:2], *joint_activations)] == [hidden_dtype] * 4
        assert q.dtype == torch.float32  # the head is float32
        policy_action, actor_trace = actor_forward(actor, obs, low, training=training)
        assert actor_trace[0][-1][1].dtype == hidden_dtype and policy_action.dtype == torch.float32
        grads = []
        if training:
            grad_action, critic_grads = critic_backward(critic, trace, (q - 1.0) / q.shape[0], low_precision=low)
            assert grad_action.dtype == torch.float32  # what the actor is handed
            grads = [*critic_grads, *actor_backward(actor, actor_trace, grad_action, low)]
        stats = [t.clone() for net in (actor, critic) for t in net.buffers() if t.is_floating_point()]
        assert all(t.dtype == torch.float32 for t in stats)
        results[low] = (q, policy_action, grads, stats)
    (q32, a32, grads32, stats32), (q16, a16, grads16, stats16) = results[False], results[True]
    assert not torch.equal(q32, q16)  # it really ran in bfloat16
    torch.testing.assert_close(q16, q32, rtol=0.02, atol=0.02)
    torch.testing.assert_close(a16, a32, rtol=0.02, atol=0.02)
    close_in_bf16(grads16, grads32, min_cosine=0.98)  # batch norm's gradients amplify the rounding a little
    if training:  # the running statistics moved alike
        torch.testing.assert_close(stats16, stats32, rtol=0.02, atol=0.005)
        assert not all(torch.equal(a, b) for a, b in zip(stats16, stats32, strict=True))
    else:  # eval mode leaves them alone
        assert all(torch.equal(a, b) for a, b in zip(stats16, stats32, strict=True))


def matrix_products_by_dtype(run) -> dict[torch.dtype, int]:
    """How many matrix products `run()` makes in each dtype."""
    from torch.utils._python_dispatch import TorchDispatchMode

    counts: dict[torch.dtype, int] = {}
    products = {torch.ops.aten.mm.default, torch.ops.aten.addmm.default, torch.ops.aten.bmm.default,
                torch.ops.aten.baddbmm.default, torch.ops.mkldnn._linear_pointwise.default}  # manual.linear_relu's

    class Count(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in products:
                dtype = args[1].dtype  # a factor (both have one dtype); _linear_pointwise ends with strings
                counts[dtype] = counts.get(dtype, 0) + 1
            return func(*args, **(kwargs or {}))

    with Count():
        run()
    return counts


def test_every_hidden_layer_product_of_a_ddpg_update_runs_in_bf16() -> None:
    values = {"actor_layers": [64, 48], "critic_layers": [64, 48], "actor_batch_norm": True, "critic_batch_norm": True}
    counts = {p: matrix_products_by_dtype(lambda p=p: DDPG(validate({**values, "precision": p}), OBS, ACT, seed=0)
                                          .update(random_batch(128, 0))) for p in ("fp32", "bf16")}
    # the float32 ones left are the heads': the target actor's and target critic's forward, the critic's forward
    # and backward (weight and input gradients), the actor's forward, the critic's at its action, the action
    # gradient through the critic's head, and the actor head's two gradients
    heads = 1 + 1 + (1 + 2) + 1 + 1 + 1 + 2
    assert counts["bf16"] == {torch.float32: heads, torch.bfloat16: counts["fp32"][torch.float32] - heads}, counts


def test_bf16_weights_follow_every_optimiser_step_and_load() -> None:
    critic, x = critic_and_batch()
    optimizer = flat_adam(critic, 1e-2)
    for _ in range(3):  # a stale bfloat16 copy would keep answering with the first weights
        q16, trace = twin_forward(*twin_layers(critic, True), x)
        optimizer.apply(twin_backward(*twin_layers(critic, True), trace, q16 - 5.0, weight_grads=True)[1])
        after, _ = twin_forward(*twin_layers(critic, True), x)
        torch.testing.assert_close(after, twin_forward(*twin_layers(critic, False), x)[0], rtol=0.02, atol=0.02)
        assert not torch.allclose(after, q16, atol=1e-3)
    other, _ = critic_and_batch(seed=1)
    flat_adam(other, 1e-2)
    critic.load_state_dict(other.state_dict())
    torch.testing.assert_close(twin_forward(*twin_layers(critic, True), x)[0],
                               twin_forward(*twin_layers(other, False), x)[0], rtol=0.02, atol=0.02)


@pytest.mark.parametrize("algorithm", [TD3, SAC, DDPG])
def test_bf16_updates_follow_float32_and_acting_stays_float32(algorithm) -> None:
    values = {"algorithm": algorithm.__name__.lower(), "actor_layers": [64, 64], "critic_layers": [64, 64],
              **({"actor_batch_norm": True, "critic_batch_norm": True} if algorithm is DDPG else {"policy_delay": 1})}
    agents = {p: algorithm(validate({**values, "precision": p}), OBS, ACT, seed=0) for p in ("fp32", "bf16")}
    obs = np.random.default_rng(0).standard_normal(OBS).astype(np.float32)
    np.testing.assert_array_equal(agents["fp32"].act(obs, explore=False), agents["bf16"].act(obs, explore=False))
    start = agents["fp32"].actor.flat_parameters.clone()
    for agent in agents.values():
        for seed in range(3):
            torch.manual_seed(seed)
            agent.update(random_batch(128, seed))
    moved32, moved16 = (agents[p].actor.flat_parameters - start for p in ("fp32", "bf16"))
    assert not torch.equal(moved32, moved16)  # it really ran in bfloat16 ...
    for net in ("actor", "critic", "actor_target", "critic_target"):  # ... in every pass of the update
        if not hasattr(agents["fp32"], net):  # SAC has no target actor
            continue
        assert getattr(agents["bf16"], net).bf16_copy.data is not None, net
        assert getattr(agents["fp32"], net).bf16_copy.data is None, net
    assert torch.nn.functional.cosine_similarity(moved32, moved16, dim=0) > 0.95


def test_training_refuses_bf16_on_a_cpu_without_bf16_products_and_a_resume_may_switch_to_fp32(
        tmp_path, monkeypatch) -> None:
    values = {**TINY, "algorithm": "sac", "actor_batch_norm": False, "critic_batch_norm": False, "epochs": 1,
              "precision": "bf16"}
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: True)
    train(validate(values), tmp_path, "r")  # a bf16 run, made where bf16 is native
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: False)  # ... and resumed on an AVX2 CPU
    for device in ("cpu", "auto"):
        with pytest.raises(ConfigError, match=r"precision bf16 needs a CPU with bfloat16 matrix units .*"
                                              r"use --set precision=fp32"):
            Trainer(validate({**values, "device": device}), tmp_path / "new")
    assert not (tmp_path / "new").exists()
    with pytest.raises(ConfigError, match="precision=fp32"):
        resume(tmp_path / "r", ["epochs=2"])
    assert resume(tmp_path / "r", ["epochs=2", "precision=fp32"]).history[-1]["step"] == 2 * TINY["steps"]
    assert read_json(tmp_path / "r" / "config.json")["precision"] == "fp32"


@pytest.mark.parametrize(("native", "extra", "chosen"), [(True, {}, "bf16"), (False, {}, "fp32"),
                                                          (True, {"algorithm": "ddpg", "dropout": 0.1}, "fp32")])
def test_precision_auto_takes_bf16_only_where_the_cpu_multiplies_in_it_and_the_run_keeps_its_choice(
        tmp_path, monkeypatch, capsys, native: bool, extra: dict, chosen: str) -> None:
    values = {**TINY, "algorithm": "sac", "actor_batch_norm": False, "critic_batch_norm": False, "epochs": 1,
              "precision": "auto", **extra}
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: native)
    train(validate(values), tmp_path, "r")
    assert f"precision: {chosen} (auto: " in capsys.readouterr().out
    assert read_json(tmp_path / "r" / "config.json")["precision"] == chosen
    monkeypatch.setattr(runtime, "cpu_has_bf16_products", lambda: not native)  # resumed on the other kind of CPU
    if chosen == "bf16":
        with pytest.raises(ConfigError, match="precision=fp32"):
            resume(tmp_path / "r", ["epochs=2"])
    else:
        assert resume(tmp_path / "r", ["epochs=2"]).history[-1]["step"] == 2 * TINY["steps"]
        assert read_json(tmp_path / "r" / "config.json")["precision"] == "fp32"
