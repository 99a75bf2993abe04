"""TD3 (Fujimoto et al. 2018, "Addressing Function Approximation Error in Actor-Critic Methods").

Twin critics with the clipped double-Q target, target policy smoothing, and a delayed actor:
the actor and all targets move once every `policy_delay` critic updates. Losses are summed over
seeds (see agents/sac.py for why).
"""

import copy

import torch

from agents.lanes import ActorCriticLanes
from agents.nets import DeterministicActor, TwinQ, adam, lane_randn, polyak
from agents.params import SHARED, Param, defaults

PARAMS = {
    **SHARED,
    "exploration_noise": Param(0.1, 0, 10, doc="std of the Gaussian noise added to actions while training",
                               source="Fujimoto et al. 2018"),
    "policy_noise": Param(0.2, 0, 10, doc="std of the target policy smoothing noise", source="Fujimoto et al. 2018"),
    "noise_clip": Param(0.5, 0, 10, doc="bound on the target policy smoothing noise", source="Fujimoto et al. 2018"),
    "policy_delay": Param(2, 1, 1000, doc="critic updates per actor and target update", source="Fujimoto et al. 2018"),
}
DEFAULTS = defaults(PARAMS)


class TD3(ActorCriticLanes):
    def __init__(self, init: list[torch.Generator], noise: list[torch.Generator], obs_dim: int, act_dim: int,
                 cfg: dict, device: torch.device) -> None:
        """One lane per seed: `init` draws each seed's initial weights, `noise` its policy noise."""
        self.cfg, self.device, self.act_dim = cfg, device, act_dim
        self.generators = noise
        self.actor = DeterministicActor(init, obs_dim, act_dim, cfg["hidden"], cfg["depth"]).to(device)
        self.critic = TwinQ(init, obs_dim, act_dim, cfg["hidden"], cfg["depth"]).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = adam(self.actor.parameters(), cfg["lr"])
        self.critic_opt = adam(self.critic.parameters(), cfg["lr"])
        # A tensor, not an int, so the checkpoint restores it in place with everything else.
        self.updates = torch.zeros((), dtype=torch.int64)

    soft_value = False  # the critic's value is the plain discounted return of the deterministic policy
    train_metrics = ("critic_loss", "actor_loss", "q")
    eval_action = "the actor's output, without exploration noise"

    @torch.no_grad()
    def act(self, obs: torch.Tensor, explore: bool) -> torch.Tensor:
        """Actions `[S, A]`; exploration adds N(0, exploration_noise) and clips to [-1, 1]."""
        action = self.actor(obs.unsqueeze(1)).squeeze(1)
        if explore:
            noise = lane_randn(self.generators, (self.act_dim,), self.device)
            action = (action + self.cfg["exploration_noise"] * noise).clamp(-1.0, 1.0)
        return action

    @torch.no_grad()
    def q_value(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """min over twin critics of Q(obs, act), `[S]` for `[S, obs]` inputs."""
        return self.critic(obs.unsqueeze(1), act.unsqueeze(1)).min(0).values.squeeze(1)

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, not_done: torch.Tensor) -> torch.Tensor:
        """y = r + gamma * not_done * min_i Q'_i(s', clip(pi'(s') + clip(eps, -c, c), -1, 1))."""
        with torch.no_grad():
            eps = lane_randn(self.generators, (next_obs.shape[1], self.act_dim), self.device)
            eps = (self.cfg["policy_noise"] * eps).clamp(-self.cfg["noise_clip"], self.cfg["noise_clip"])
            next_act = (self.actor_target(next_obs) + eps).clamp(-1.0, 1.0)
            next_q = self.critic_target(next_obs, next_act).min(0).values
            return reward + self.cfg["gamma"] * not_done * next_q

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One critic step; every `policy_delay`-th call also an actor step and target updates."""
        y = self.target(batch["reward"], batch["next_obs"], batch["not_done"])
        q = self.critic(batch["obs"], batch["action"])
        critic_loss = ((q - y) ** 2).mean(-1).sum(0)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.sum().backward()
        self.critic_opt.step()
        metrics = {"critic_loss": critic_loss.detach(), "q": q.detach().mean((0, 2))}

        self.updates += 1
        if int(self.updates) % self.cfg["policy_delay"] == 0:
            actor_loss = -self.critic(batch["obs"], self.actor(batch["obs"]))[0].mean(-1)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.sum().backward(inputs=list(self.actor.parameters()))
            self.actor_opt.step()
            polyak(self.critic_target, self.critic, self.cfg["tau"])
            polyak(self.actor_target, self.actor, self.cfg["tau"])
            metrics["actor_loss"] = actor_loss.detach()
        return metrics

    def parts(self) -> dict[str, object]:
        """Everything a checkpoint must hold to resume this agent exactly."""
        return {
            "actor": self.actor, "critic": self.critic, "actor_target": self.actor_target,
            "critic_target": self.critic_target, "actor_opt": self.actor_opt,
            "critic_opt": self.critic_opt, "generators": self.generators, "updates": self.updates,
        }

    def explain(self, obs: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        return {}  # a deterministic policy has no log-probability to show
