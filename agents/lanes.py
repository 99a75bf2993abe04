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


class ActorCriticLanes:
    """What the harness asks of an agent about one seed, for agents that keep an `actor` and a
    `critic` with every seed's weights stacked, and one noise generator per seed."""

    actor: nn.Module
    critic: nn.Module
    generators: list[torch.Generator]

    def finite(self) -> torch.Tensor:
        """`[S]`: whether each seed's actor weights are finite (a diverged critic shows in its loss)."""
        return finite_lanes(self.actor, len(self.generators))

    def policy_state(self, lane: int) -> dict[str, dict[str, torch.Tensor]]:
        """Seed `lane`'s actor and critic, for a policy file."""
        lanes = len(self.generators)
        return {"actor": lane_state(self.actor, lane, lanes), "critic": lane_state(self.critic, lane, lanes)}

    def load_policy_state(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
