"""PPO's minibatch step and the value net's regression by hand: the backend of algos/ppo.py and algos/trpo.py.

The passes of PPO.reference_step and TRPO.reference_value_step with the chain rule written out, for their plain
MLPs (tanh or ReLU, algos/onpolicy.py): for a layer y = act(x W' + b) and dL/dy, dL/dW = g' x, dL/db = sum g and
dL/dx = g W with g = dL/dy * act'(y) (tanh' = 1 - y^2). Of the loss (eqs. 6-9, with z = (a - mu) / sigma):

    d log pi / d mu = z / sigma,   d log pi / d log_std = z^2 - 1,   d r / d log pi = r
    d L_CLIP / d r  = A / B where min() takes the unclipped term r A (it is never larger), else 0
    d S / d log_std = 1,           d L_VF / d V = 2 (V - R) / B   (0 where value clipping holds V back)

(torch.minimum splits a tie's gradient in halves; a tie is the unclipped ratio inside the clip, where both halves
are A / B.) Gradients are written into each net's flat gradient (its FlatAdam's order). For nets this small an
autograd step is bookkeeping more than arithmetic: the walker's PPO minibatch ran ~660 us by autograd here.
tests/test_onpolicy.py checks these steps against the reference.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from arise.fast.flat import FlatAdam

LOG_2PI = math.log(2 * math.pi)


class MlpPass:
    """Forward and backward of one flattened MLP (algos.onpolicy.MLP), its gradients into a flat buffer."""

    def __init__(self, owner: nn.Module, mlp: nn.Module) -> None:
        self.layers = [(layer.weight, layer.bias) for layer in mlp.layers]  # views of the flat parameters
        self.tanh = mlp.activation is torch.tanh
        # where each layer's weight and bias lie in the owner's flat order (its FlatAdam's)
        self.spans = [tuple((owner.flat_offsets[id(p)], p.shape) for p in layer) for layer in self.layers]
        self.grad = torch.zeros_like(owner.flat_parameters)
        self.grad_views = self.views_of(self.grad)

    def views_of(self, flat: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(weight, bias) of each layer as views of a flat vector in the owner's order."""
        return [tuple(flat[offset:offset + shape.numel()].view(shape) for offset, shape in layer)
                for layer in self.spans]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """[x, each hidden layer's output, the output]: what backward reads."""
        activations = [x]
        *hidden, (weight, bias) = self.layers
        for hidden_weight, hidden_bias in hidden:
            x = torch.addmm(hidden_bias, x, hidden_weight.t())
            x = x.tanh_() if self.tanh else x.relu_()
            activations.append(x)
        activations.append(torch.addmm(bias, x, weight.t()))
        return activations

    def backward(self, activations: list[torch.Tensor], grad: torch.Tensor) -> None:
        """Weight and bias gradients from dL/d(output), into self.grad."""
        for depth in range(len(self.layers) - 1, -1, -1):
            grad_weight, grad_bias = self.grad_views[depth]
            torch.mm(grad.t(), activations[depth], out=grad_weight)
            torch.sum(grad, 0, out=grad_bias)
            if depth:
                grad = grad @ self.layers[depth][0]
                below = activations[depth]
                grad = grad.addcmul_(grad, below.square(), value=-1.0) if self.tanh else grad.mul_(below > 0)


    def jvp(self, activations: list[torch.Tensor], direction: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """d(output) along a direction in parameter space ((dW, db) a layer), at forward's activations: for
        y = act(x W' + b), dy = act'(y) * (dx W' + x dW' + db)."""
        grad = None
        for depth, ((weight, _), (d_weight, d_bias)) in enumerate(zip(self.layers, direction, strict=True)):
            tangent = torch.addmm(d_bias, activations[depth], d_weight.t())
            if grad is not None:
                tangent.addmm_(grad, weight.t())
            if depth == len(self.layers) - 1:
                return tangent
            above = activations[depth + 1]
            grad = tangent.addcmul_(tangent, above.square(), value=-1.0) if self.tanh else tangent.mul_(above > 0)
        raise AssertionError("an MLP has at least one layer")


class PPOByHand:
    """One PPO minibatch step (PPO.reference_step's arithmetic) on a policy and value net flattened by FlatAdam."""

    def __init__(self, policy: nn.Module, value: nn.Module, actor_optimizer: FlatAdam,
                 critic_optimizer: FlatAdam) -> None:
        self.policy, self.value = MlpPass(policy, policy.mean), MlpPass(value, value.net)
        self.log_std = policy.log_std
        offset = policy.flat_offsets[id(policy.log_std)]
        self.grad_log_std = self.policy.grad[offset:offset + policy.log_std.numel()]
        self.actor_optimizer, self.critic_optimizer = actor_optimizer, critic_optimizer

    @torch.no_grad()
    def step(self, obs: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor,
             returns: torch.Tensor, clip_range: float, ent_coef: float, vf_coef: float,
             max_grad_norm: float) -> torch.Tensor:
        """Returns (policy loss, value loss, entropy, approx KL, clip fraction), as the reference step."""
        size, log_std = len(obs), self.log_std
        policy_trace, value_trace = self.policy.forward(obs), self.value.forward(obs)
        inverse_std = (-log_std).exp()
        z = (actions - policy_trace[-1]) * inverse_std
        z_squared = z.square()
        log_ratio = (-0.5 * z_squared.sum(1) - (log_std.sum() + 0.5 * LOG_2PI * len(log_std))) - old_log_probs
        ratio = log_ratio.exp()
        unclipped, clipped = ratio * advantages, ratio.clamp(1 - clip_range, 1 + clip_range) * advantages
        policy_loss = -torch.minimum(unclipped, clipped).mean()
        grad_values = value_trace[-1].squeeze(1) - returns
        value_loss = grad_values.square().mean()
        entropy = (log_std + 0.5 * (1.0 + LOG_2PI)).sum()

        grad_log_prob = (advantages * (unclipped <= clipped)).mul_(ratio).mul_(-1.0 / size)
        self.policy.backward(policy_trace, (z * inverse_std).mul_(grad_log_prob[:, None]))
        torch.mv((z_squared - 1).t(), grad_log_prob, out=self.grad_log_std)
        self.grad_log_std.sub_(ent_coef)
        self.value.backward(value_trace, grad_values.mul_(2.0 * vf_coef / size)[:, None])
        norm = torch.cat([self.policy.grad, self.value.grad]).norm()  # clipped together, as clip_grad_norm_
        scale = (max_grad_norm / (norm + 1e-6)).clamp(max=1.0)
        self.actor_optimizer.apply_flat(self.policy.grad.mul_(scale))
        self.critic_optimizer.apply_flat(self.value.grad.mul_(scale))
        approx_kl = ((ratio - 1) - log_ratio).mean()
        clip_fraction = ((ratio - 1).abs() > clip_range).float().mean()
        return torch.stack([policy_loss, value_loss, entropy, approx_kl, clip_fraction])


class ValueByHand:
    """One Adam step of a value net on the mean squared error to its returns (TRPO.reference_value_step)."""

    def __init__(self, value: nn.Module, optimizer: FlatAdam) -> None:
        self.value, self.optimizer = MlpPass(value, value.net), optimizer

    @torch.no_grad()
    def step(self, obs: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        trace = self.value.forward(obs)
        error = trace[-1].squeeze(1) - returns
        loss = error.square().mean()
        self.value.backward(trace, error.mul_(2.0 / len(obs))[:, None])
        self.optimizer.apply_flat(self.value.grad)
        return loss


class FisherByHand:
    """TRPO's Fisher-vector product (F + damping I) v at the rollout's policy, F the Hessian of the mean KL there,
    without differentiating twice. For the Gaussian policy of algos/onpolicy.py, at theta_old (mu = mu_old):

        d2 KL / d mu_i^2 = 1 / sigma_i^2,   d2 KL / d log_std_i^2 = 2,   d2 KL / d mu_i d log_std_i = 0

    and the terms through mu's own second derivatives are multiplied by mu - mu_old = 0, so with J the mean's
    Jacobian per state, F v = [J' (J v_mu / sigma^2) / B, 2 v_log_std]: one forward-mode and one backward pass.
    tests/test_onpolicy.py checks it against TRPO's reference, autograd's Hessian-vector product."""

    def __init__(self, policy: nn.Module) -> None:
        self.mean = MlpPass(policy, policy.mean)
        self.log_std = policy.log_std
        offset = policy.flat_offsets[id(policy.log_std)]
        self.log_std_span = slice(offset, offset + policy.log_std.numel())
        self.trace: list[torch.Tensor] = []

    @torch.no_grad()
    def at(self, obs: torch.Tensor) -> None:
        """The rollout's states at the current (old) policy: what each product reads."""
        self.trace = self.mean.forward(obs)
        self.scale = (-2 * self.log_std).exp() / len(obs)  # 1 / (sigma^2 B)

    @torch.no_grad()
    def __call__(self, v: torch.Tensor, damping: float) -> torch.Tensor:
        tangent = self.mean.jvp(self.trace, self.mean.views_of(v))
        self.mean.backward(self.trace, tangent.mul_(self.scale))
        product = self.mean.grad.add(v, alpha=damping)
        product[self.log_std_span] += 2 * v[self.log_std_span]
        return product
