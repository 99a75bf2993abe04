"""Networks with a leading lane dimension: one weight tensor holds every seed's network.

A lane is one independent network (one seed, or one of a seed's twin critics). Stacking lanes
turns S small matmuls into one batched matmul; each lane is initialised from its own generator,
so a lane's weights do not depend on which other lanes share the tensor.
"""

import math
from collections.abc import Iterable

import torch
from torch import nn


class LaneLinear(nn.Module):
    """`y[l] = x[l] @ W[l] + b[l]` for every lane l, as one `baddbmm`."""

    def __init__(self, generators: list[torch.Generator], n_in: int, n_out: int) -> None:
        super().__init__()
        # Same distribution as torch.nn.Linear's default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
        bound = 1.0 / math.sqrt(n_in)
        weights, biases = [], []
        for g in generators:
            weights.append(torch.empty(n_in, n_out).uniform_(-bound, bound, generator=g))
            biases.append(torch.empty(1, n_out).uniform_(-bound, bound, generator=g))
        self.weight = nn.Parameter(torch.stack(weights))
        self.bias = nn.Parameter(torch.stack(biases))

    def padded(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Weight and bias, with a zero second output column where there is a single output.

        With one lane, a single output column takes a matrix-vector kernel that rounds differently
        from the batched one, so a seed's numbers would depend on the size of its group. The zero
        column keeps every lane count on the same kernel; callers keep the first column.
        """
        if self.weight.shape[-1] == 1:
            return (torch.cat([self.weight, torch.zeros_like(self.weight)], -1),
                    torch.cat([self.bias, torch.zeros_like(self.bias)], -1))
        return self.weight, self.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weight, bias = self.padded()
        y = torch.baddbmm(bias, x, weight)
        return y[..., :1] if self.weight.shape[-1] == 1 else y


class LaneOutput(LaneLinear):
    """The last layer of a `LaneMLP`: its output is fp32 even when its input is bf16 (autocast).

    bf16 keeps 8 significant bits, so a Q value near 100 (DMC returns at gamma 0.99) would be
    rounded to a multiple of 0.5, and the policy's mean and log std to 2-3 digits. Casting the
    `[lanes, batch, hidden]` input to fp32 instead cost bf16 a fifth of its speed, so the matmul
    stays bf16 and runs twice: baddbmm adds its bias before rounding, so a second pass given the
    first pass's rounded result as a negative bias returns what that rounding dropped.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.is_autocast_enabled(x.device.type):
            return super().forward(x)
        weight, bias = self.padded()
        x, weight = x.bfloat16(), weight.bfloat16()
        with torch.no_grad():
            rounded = torch.bmm(x, weight)
        rest = torch.baddbmm(-rounded, x, weight)  # the gradient flows through this pass only
        y = rounded.float() + rest.float() + bias
        return y[..., :1] if self.weight.shape[-1] == 1 else y


class _ReLU16(torch.autograd.Function):
    """In-place ReLU of a bf16 tensor through its int16 view.

    A bf16 value and its int16 view share their sign, so clamping the view at 0 is ReLU, with the
    same bits as torch.relu for every non-NaN input. torch's CPU kernels widen each bf16 element
    to fp32; on a `[10, 256, 256]` activation here the integer clamp took 33-48 us against
    210-380 us, and the backward's mask 300 against 510 us (docs/performance.md).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x.view(torch.int16).clamp_min_(0)
        ctx.mark_dirty(x)
        ctx.save_for_backward(x)
        return x

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.threshold_backward(grad.view(torch.int16), y.view(torch.int16), 0).view(torch.bfloat16)


class ReLU(nn.Module):
    """In-place ReLU; bf16 activations (under autocast) take the integer path of `_ReLU16`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _ReLU16.apply(x) if x.dtype == torch.bfloat16 else torch.relu_(x)


class LaneMLP(nn.Sequential):
    """ReLU MLP over lanes: input `[L, B, n_in]`, output `[L, B, n_out]`."""

    def __init__(
        self, generators: list[torch.Generator], n_in: int, hidden: int, depth: int, n_out: int
    ) -> None:
        sizes = [n_in] + [hidden] * depth
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            layers += [LaneLinear(generators, a, b), ReLU()]
        layers.append(LaneOutput(generators, sizes[-1], n_out))
        super().__init__(*layers)


class TwinQ(nn.Module):
    """`n_q` critics per seed, stored as `S * n_q` lanes so all of them run in one matmul."""

    def __init__(
        self,
        generators: list[torch.Generator],
        obs_dim: int,
        act_dim: int,
        hidden: int,
        depth: int,
        n_q: int = 2,
    ) -> None:
        super().__init__()
        self.n_q = n_q
        lane_gens = [g for g in generators for _ in range(n_q)]
        self.net = LaneMLP(lane_gens, obs_dim + act_dim, hidden, depth, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """`[S, B, obs]`, `[S, B, act]` -> Q values `[n_q, S, B]`."""
        s, b, _ = obs.shape
        x = torch.cat([obs, act], dim=-1)
        x = x.unsqueeze(1).expand(s, self.n_q, b, x.shape[-1]).reshape(s * self.n_q, b, -1)
        return self.net(x).view(s, self.n_q, b).transpose(0, 1)


def polyak(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * online, in place."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


def adam(params: Iterable[torch.Tensor], lr: float) -> torch.optim.Adam:
    """Adam over lane-stacked weights, by torch's for-each implementation, not its fused one.

    The fused CPU kernel rounds an element differently in its vectorised loop than in its scalar
    tail, so a lane's weights would depend, in the last bit now and then, on where the lane sits
    in the stacked tensor: on how many seeds share its group. The for-each steps round every
    element alike.
    """
    return torch.optim.Adam(params, lr=lr, foreach=True)


def lane_randn(generators: list[torch.Generator], shape: tuple[int, ...], device: torch.device) -> torch.Tensor:
    """Standard normal noise `[S, *shape]`, lane k drawn from generator k only."""
    return torch.stack([torch.randn(shape, generator=g, device=device) for g in generators])


class DeterministicActor(nn.Module):
    """a = tanh(f(s)), the deterministic policy of DDPG and TD3."""

    def __init__(self, generators: list[torch.Generator], obs_dim: int, act_dim: int, hidden: int, depth: int) -> None:
        super().__init__()
        self.net = LaneMLP(generators, obs_dim, hidden, depth, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))
