"""The agent interface: everything the training loop, checkpoints, policy files and recordings ask
of an agent, so that the harness never reaches inside one.

An agent holds the S seeds (lanes) of a run group, trained together: every tensor it takes or
returns has a leading seed dimension, and lane k's numbers never depend on another lane's.
agents/sac.py implements it in full; docs/agents.md walks through writing an agent of your own.
"""

from typing import ClassVar, Protocol

import torch


class Agent(Protocol):
    # True where the critic learns a soft value (future entropy bonuses included): the agent is
    # then also a `SoftCritic`, and the loop measures the soft return that critic predicts.
    soft_value: ClassVar[bool]
    # The names of `update`'s metrics that train.parquet keeps under those names, as means over each
    # training episode; any other metric it returns is kept as `<agent>/<metric>` (`store.own_column`).
    train_metrics: ClassVar[tuple[str, ...]]
    # The action evaluations score, `act(obs, explore=False)`, in words: config.json's protocol says
    # "deterministic: " and these ("tanh of the mean").
    eval_action: ClassVar[str]
    device: torch.device  # where observations go before `act`

    def __init__(self, init: list[torch.Generator], noise: list[torch.Generator], obs_dim: int, act_dim: int,
                 cfg: dict, device: torch.device) -> None:
        """`init[k]` draws seed k's initial weights and `noise[k]` its policy noise; `cfg` is the run's
        resolved configuration: the loop's keys and the agent's `PARAMS`."""

    def act(self, obs: torch.Tensor, explore: bool) -> torch.Tensor:
        """Actions in [-1, 1], `[S, A]` for observations `[S, obs]`; `explore=False` is the policy
        that evaluations score."""

    def q_value(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The critic's one estimate of Q(obs, act), `[S]`: evaluations set it beside the return it
        predicts. An agent of several critics says which reduction it is (SAC: their minimum)."""

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One learning step on a replay batch of B transitions per seed: `obs` and `next_obs`
        `[S, B, obs]`, `action` `[S, B, A]`, `reward` and `not_done` `[S, B]`; returns metrics `[S]` by
        name, which train.parquet keeps as episode means."""

    def parts(self) -> dict[str, object]:
        """Everything a checkpoint must hold to resume exactly: modules, optimizers, tensors and lists
        of generators, by name, restored in place."""

    def finite(self) -> torch.Tensor:
        """`[S]` booleans: whether each seed's weights are finite. A seed whose weights are not is
        failed as diverged."""

    def policy_state(self, lane: int) -> dict[str, dict[str, torch.Tensor]]:
        """Seed `lane`'s weights as plain tensors, for a policy file: what `load_policy_state` of a
        one-seed agent of the same configuration reads back to act as that seed."""

    def load_policy_state(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        """Load what `policy_state` gave (into a one-seed agent); raises KeyError or RuntimeError
        where it does not fit."""

    def explain(self, obs: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """Series a recording plots per step beside Q, each `[S]`, for evaluation actions `[S, A]`
        (SAC's log_prob, log pi(a|s)); `{}` where the agent has none. A name is the series' entity
        name, beside the recording's own q, action, reward, return, camera, scene and about."""

    @classmethod
    def check_params(cls, cfg: dict) -> str | None:
        """Optional. What is wrong with a resolved configuration as a whole, in one line, or None:
        values each within their bounds that the agent still cannot train with (SAC's log_std_min
        at or above its log_std_max). The harness asks while it plans, so that a bad combination
        fails at `--dry-run` rather than in a worker; `cfg` is a copy."""


class SoftCritic(Agent, Protocol):
    """An agent whose critic learns a soft value: the loop measures the soft return it predicts on
    episodes of the stochastic policy."""

    def sample_with_log_prob(self, obs: torch.Tensor, generators: list[torch.Generator]
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """A policy sample per seed and its log-probability: `[S, A]` and `[S]` for `[S, obs]`,
        its noise drawn from `generators` (one per seed), never from the agent's own streams:
        the loop measures with it, and a measurement must not change what trains."""

    def temperature(self) -> torch.Tensor:
        """The entropy bonus' weight alpha per seed, `[S]`."""


def _methods(protocol: type) -> list[str]:
    """The public methods a protocol defines, classmethods included (a classmethod object is not callable)."""
    return [name for name, value in vars(protocol).items()
            if (callable(value) or isinstance(value, classmethod)) and not name.startswith("_")]


# Members an agent may leave out; the harness then does without them.
OPTIONAL = ("check_params",)


def missing(cls: type) -> list[str]:
    """What `cls` lacks of the interface (its methods, `soft_value`, `train_metrics` and `eval_action`;
    a soft critic's two more)."""
    soft = getattr(cls, "soft_value", None)
    wanted = [name for name in _methods(Agent) + (_methods(SoftCritic) if soft is True else [])
              if name not in OPTIONAL]
    lacks = [name for name in wanted if not callable(getattr(cls, name, None))]
    if not isinstance(soft, bool):
        lacks.append("soft_value (True or False)")
    metrics = getattr(cls, "train_metrics", None)
    if not isinstance(metrics, tuple) or not all(isinstance(name, str) for name in metrics):
        lacks.append("train_metrics (a tuple of metric names)")
    if not isinstance(getattr(cls, "eval_action", None), str):
        lacks.append("eval_action (its deterministic action in words)")
    return lacks
