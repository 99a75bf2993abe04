"""A SAC variant from outside the harness: the temperature learns toward an entropy target of
-entropy_scale * dim(A) instead of SAC's -dim(A), and recordings show the twin critics' gap.

    harness run --suite smoke --agents my_sac:ScaledEntropySAC --set entropy_scale=0.5
"""

import torch

from agents import sac
from agents.params import Param


class ScaledEntropySAC(sac.SAC):
    """SAC, temperature learned toward entropy -entropy_scale * dim(A)"""

    # Every key of SAC's, and one more. At entropy_scale = 1 this is SAC, number for number.
    PARAMS = {**sac.PARAMS, "entropy_scale": Param(0.5, 0, 10, doc="target entropy is -entropy_scale * dim(A)")}

    def __init__(self, init: list[torch.Generator], noise: list[torch.Generator], obs_dim: int, act_dim: int,
                 cfg: dict, device: torch.device) -> None:
        super().__init__(init, noise, obs_dim, act_dim, cfg, device)
        self.target_entropy = -cfg["entropy_scale"] * act_dim

    @torch.no_grad()
    def explain(self, obs: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """SAC's log_prob, and |Q1 - Q2| of the action: where the twin critics disagree."""
        q1, q2 = self.critic(obs.unsqueeze(1), action.unsqueeze(1)).squeeze(2)
        return {**super().explain(obs, action), "q_gap": (q1 - q2).abs()}
