"""One seed's share of a group's stacked weights (agents/nets.py): for its policy file, and for
telling which seeds have diverged."""

import torch
from torch import nn


def lane_state(module: nn.Module, lane: int, lanes: int) -> dict[str, torch.Tensor]:
    """Seed `lane`'s slice of every tensor of `module`'s state dict, each of first dimension `lanes * m`."""
    out = {}
    for key, value in module.state_dict().items():
        m = value.shape[0] // lanes
        out[key] = value[lane * m:(lane + 1) * m].clone()
    return out


def finite_lanes(module: nn.Module, lanes: int) -> torch.Tensor:
    """`[lanes]` booleans: whether every parameter of each seed is finite."""
    finite = torch.ones(lanes, dtype=torch.bool, device=next(module.parameters()).device)
    for p in module.parameters():
        finite &= torch.isfinite(p.detach()).reshape(lanes, -1).all(1)
    return finite
