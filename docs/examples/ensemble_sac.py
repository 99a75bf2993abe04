"""A starter to copy: SAC with an ensemble of n_q critics whose target takes the minimum over a
random m_q of them (REDQ's target, Chen et al. 2021), written in the places an agent of your own
changes. Its actor ascends SAC's minimum over all n_q critics (REDQ's ascends their mean: override
`update` for that).

    harness run --suite smoke --agents ensemble_sac:EnsembleSAC,sac --set n_q=10 --set updates_per_step=20
    harness check-agent ensemble_sac:EnsembleSAC
"""

import torch

from agents import sac
from agents.nets import TwinQ
from agents.params import Param


class EnsembleSAC(sac.SAC):
    """SAC, an ensemble of n_q critics, target the minimum over a random m_q of them"""

    # SAC's keys and two more; `harness list --params ensemble_sac:EnsembleSAC` shows them all.
    PARAMS = {**sac.PARAMS,
              "n_q": Param(4, 1, 100, doc="critics per seed"),
              "m_q": Param(2, 1, 100, doc="critics the target takes the minimum over, drawn anew at each update")}

    @classmethod
    def check_params(cls, cfg: dict) -> str | None:
        """Asked at planning: a combination of keys this agent cannot train with."""
        if cfg["m_q"] > cfg["n_q"]:
            return f"m_q ({cfg['m_q']}) must be at most n_q ({cfg['n_q']})"
        return super().check_params(cfg)

    def make_critic(self, init: list[torch.Generator], obs_dim: int, act_dim: int) -> torch.nn.Module:
        """n_q critics per seed, as one module: Q values `[n_q, S, B]`."""
        return TwinQ(init, obs_dim, act_dim, self.cfg["hidden"], self.cfg["depth"], n_q=self.cfg["n_q"])

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, not_done: torch.Tensor) -> torch.Tensor:
        """y = r + gamma * not_done * (min over m_q random critics of Q'(s', a') - alpha * log pi(a'|s')).
        Seed k's critics are drawn from its own generator, never torch's global one, so that its
        numbers are the same alone and in a group and after a resume."""
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(next_obs, self._noise(next_obs.shape[1]))
            next_q = self.critic_target(next_obs, next_act).transpose(0, 1)  # [S, n_q, B]
            picked = torch.stack([torch.randperm(self.cfg["n_q"], generator=g, device=self.device)[:self.cfg["m_q"]]
                                  for g in self.generators])  # [S, m_q]
            chosen = next_q.gather(1, picked.unsqueeze(2).expand(-1, -1, next_q.shape[2]))
            alpha = self.log_alpha.exp().unsqueeze(1)
            return reward + self.cfg["gamma"] * not_done * (chosen.min(1).values - alpha * next_logp)

    @torch.no_grad()
    def q_value(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The mean of the n_q critics' Q(obs, act), `[S]`: each learns toward the same target, and
        evaluations compare it with the return. It draws no random number: it is no part of training."""
        return self.critic(obs.unsqueeze(1), act.unsqueeze(1)).mean(0).squeeze(1)
