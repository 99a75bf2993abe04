"""Soft Actor-Critic for a group of seeds trained together (leading seed dimension S).

Haarnoja et al. 2018, "Soft Actor-Critic: Off-Policy Maximum Entropy Deep RL with a Stochastic
Actor" (fixed temperature, agent `sac-fixed`) and "Soft Actor-Critic Algorithms and Applications"
(temperature learned toward a target entropy of -dim(A), agent `sac`).

Every loss is a mean over the minibatch and a *sum* over seeds: the gradient of lane k's
parameters is then exactly lane k's own gradient, and Adam, being elementwise, acts as S
independent optimizers.
"""

import copy
import math

import torch
import torch.nn.functional as F

from agents.lanes import ActorCriticLanes
from agents.nets import LaneMLP, TwinQ, adam, lane_randn, polyak
from agents.params import SHARED, Param, defaults

PARAMS = {
    **SHARED,
    "alpha": Param(0.1, 0, 1e4, low_open=True, doc="entropy temperature; its initial value where learn_alpha",
                   source="pytorch_sac on DMC (rewards in [0, 1])"),
    "learn_alpha": Param(True, doc="learn the temperature toward a target entropy of -dim(A)",
                         source="Haarnoja et al. 2018b"),
    # log_std_min < log_std_max: SAC.check_params
    "log_std_min": Param(-5.0, -20, 5, doc="lower bound of the policy's log std, before tanh", source="pytorch_sac"),
    "log_std_max": Param(2.0, -20, 5, doc="upper bound of the policy's log std, before tanh", source="pytorch_sac"),
}
DEFAULTS = defaults(PARAMS)


def squashed_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log pi(tanh(u)) for u ~ N(mean, exp(log_std)), summed over action dimensions.

    The tanh change of variables subtracts log(1 - tanh(u)^2), written as
    2 * (log 2 - u - softplus(-2u)) so it stays finite where tanh(u) rounds to +-1.
    """
    gauss = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    correction = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (gauss - correction).sum(-1)


class Actor(torch.nn.Module):
    """Tanh-squashed diagonal Gaussian policy."""

    def __init__(self, generators: list[torch.Generator], obs_dim: int, act_dim: int, cfg: dict) -> None:
        super().__init__()
        self.net = LaneMLP(generators, obs_dim, cfg["hidden"], cfg["depth"], 2 * act_dim)
        self.log_std_min, self.log_std_max = cfg["log_std_min"], cfg["log_std_max"]

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.net(obs).chunk(2, dim=-1)
        # Soft bound on log std (as in pytorch_sac) keeps gradients alive at the limits.
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1)
        return mean, log_std

    def sample(self, obs: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action tanh(mean + std * noise) and its log-probability `[S, B]`."""
        mean, log_std = self(obs)
        u = mean + log_std.exp() * noise
        return torch.tanh(u), squashed_log_prob(u, mean, log_std)


class SAC(ActorCriticLanes):
    def __init__(self, init: list[torch.Generator], noise: list[torch.Generator], obs_dim: int, act_dim: int,
                 cfg: dict, device: torch.device) -> None:
        """One lane per seed: `init` draws each seed's initial weights, `noise` its policy noise."""
        self.cfg, self.device, self.act_dim = cfg, device, act_dim
        self.generators = noise
        self.actor = Actor(init, obs_dim, act_dim, cfg).to(device)
        self.critic = self.make_critic(init, obs_dim, act_dim).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.full((len(init),), math.log(cfg["alpha"]), device=device,
                                    requires_grad=cfg["learn_alpha"])
        self.target_entropy = -float(act_dim)
        self.actor_opt = adam(self.actor.parameters(), cfg["lr"])
        self.critic_opt = adam(self.critic.parameters(), cfg["lr"])
        self.alpha_opt = adam([self.log_alpha], cfg["lr"]) if cfg["learn_alpha"] else None

    def make_critic(self, init: list[torch.Generator], obs_dim: int, act_dim: int) -> torch.nn.Module:
        """The critic, a module from `[S, B, obs]` and `[S, B, A]` to Q values `[N, S, B]` of N critics
        per seed, their weights drawn from `init`: SAC's twin critics (N = 2). The hook a subclass
        replaces them by (an ensemble, other networks); SAC takes the minimum over the N in `target`,
        in its actor's loss and in `q_value`, and a subclass overrides those that should differ."""
        return TwinQ(init, obs_dim, act_dim, self.cfg["hidden"], self.cfg["depth"])

    @classmethod
    def check_params(cls, cfg: dict) -> str | None:
        """The policy's log std lives in [log_std_min, log_std_max]: an empty or reversed range."""
        if cfg["log_std_min"] >= cfg["log_std_max"]:
            return f"log_std_min ({cfg['log_std_min']:g}) must be below log_std_max ({cfg['log_std_max']:g})"
        return None

    def _noise(self, batch: int) -> torch.Tensor:
        return lane_randn(self.generators, (batch, self.act_dim), self.device)

    # The critic learns a *soft* value (future entropy bonuses included) of the stochastic policy:
    # what it is compared with is that policy's soft return (`sample_with_log_prob`, `temperature`).
    soft_value = True
    train_metrics = ("critic_loss", "actor_loss", "alpha", "entropy", "q")
    eval_action = "tanh of the mean"

    @torch.no_grad()
    def sample_with_log_prob(self, obs: torch.Tensor, generators: list[torch.Generator]
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """A policy sample per seed and its log-probability: `[S, A]` and `[S]` for `[S, obs]`, with
        noise from `generators`, not the training stream."""
        noise = lane_randn(generators, (1, self.act_dim), self.device)
        action, log_prob = self.actor.sample(obs.unsqueeze(1), noise)
        return action.squeeze(1), log_prob.squeeze(1)

    def temperature(self) -> torch.Tensor:
        """alpha per seed, `[S]`."""
        return self.log_alpha.detach().exp()

    @torch.no_grad()
    def act(self, obs: torch.Tensor, explore: bool) -> torch.Tensor:
        """Actions `[S, A]` for observations `[S, obs]`; the deterministic action is tanh(mean)."""
        if explore:
            return self.actor.sample(obs.unsqueeze(1), self._noise(1))[0].squeeze(1)
        return torch.tanh(self.actor(obs.unsqueeze(1))[0]).squeeze(1)

    @torch.no_grad()
    def q_value(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """min over twin critics of Q(obs, act), `[S]` for `[S, obs]` inputs."""
        return self.critic(obs.unsqueeze(1), act.unsqueeze(1)).min(0).values.squeeze(1)

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, not_done: torch.Tensor) -> torch.Tensor:
        """y = r + gamma * not_done * (min_i Q'_i(s', a') - alpha * log pi(a'|s')), a' ~ pi(s')."""
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(next_obs, self._noise(next_obs.shape[1]))
            next_q = self.critic_target(next_obs, next_act).min(0).values
            alpha = self.log_alpha.exp().unsqueeze(1)
            return reward + self.cfg["gamma"] * not_done * (next_q - alpha * next_logp)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One gradient step of critics, actor and temperature; returns per-seed metrics `[S]`."""
        y = self.target(batch["reward"], batch["next_obs"], batch["not_done"])
        q = self.critic(batch["obs"], batch["action"])
        critic_loss = ((q - y) ** 2).mean(-1).sum(0)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_opt.step()

        act, logp = self.actor.sample(batch["obs"], self._noise(batch["obs"].shape[1]))
        alpha = self.log_alpha.exp().detach()
        q_pi = self.critic(batch["obs"], act).min(0).values
        actor_loss = (alpha.unsqueeze(1) * logp - q_pi).mean(-1)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=list(self.actor.parameters()))
        self.actor_opt.step()

        entropy = -logp.detach().mean(-1)
        if self.alpha_opt is not None:
            # d/d(log alpha) of alpha * (entropy - H_target): alpha falls while the policy's
            # entropy is above the target and rises once it drops below.
            alpha_loss = self.log_alpha.exp() * (entropy - self.target_entropy)
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.sum().backward()
            self.alpha_opt.step()

        polyak(self.critic_target, self.critic, self.cfg["tau"])
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "alpha": alpha,
            "entropy": entropy,
            "q": q.detach().mean((0, 2)),
        }

    def parts(self) -> dict[str, object]:
        """Everything a checkpoint must hold to resume this agent exactly."""
        parts = {
            "actor": self.actor, "critic": self.critic, "critic_target": self.critic_target,
            "actor_opt": self.actor_opt, "critic_opt": self.critic_opt,
            "log_alpha": self.log_alpha, "generators": self.generators,
        }
        if self.alpha_opt is not None:
            parts["alpha_opt"] = self.alpha_opt
        return parts

    @torch.no_grad()
    def explain(self, obs: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """log pi(a|s) of evaluation actions, tanh(mean): the policy's density at its own mode."""
        mean, log_std = self.actor(obs.unsqueeze(1))
        return {"log_prob": squashed_log_prob(mean, mean, log_std)[:, 0]}
