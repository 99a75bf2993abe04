"""Evaluations while a group trains: the deterministic policy scored (evals.parquet) and, for a soft
critic, the stochastic policy's soft return set beside that critic's Q (values.parquet), at step
0, every `eval_every` steps and at the end. They play on environments and random streams of their
own, so that training draws what it would without them.
"""

from collections.abc import Callable

import numpy as np
import torch

from agents.protocol import Agent, SoftCritic
from harness import rollouts, seeding
from harness.env import Env, make
from harness.group import GroupSpec


def evaluate(agent: Agent, envs: list[Env], episodes: int, gamma: float, cast, captures: dict | None = None) -> np.ndarray:
    """`[S, episodes, 3]`: return, discounted return and the critic's Q at the first state.

    `captures` (lane -> `record.Capture`) record that lane's first episode while it is scored, so
    a recording is one of the evaluation's own episodes.
    """
    s = len(envs)
    out = np.zeros((s, episodes, 3))
    for ep in range(episodes):
        obs = np.stack([env.reset() for env in envs])
        recording = (captures or {}) if ep == 0 else {}
        for capture in recording.values():
            capture.begin()
        done = np.zeros(s, dtype=bool)
        discount = 1.0
        with cast:
            first = torch.as_tensor(obs, device=agent.device)
            out[:, ep, 2] = agent.q_value(first, agent.act(first, explore=False)).float().cpu().numpy()
        while not done.all():
            with cast:
                obs_t = torch.as_tensor(obs, device=agent.device)
                action_t = agent.act(obs_t, explore=False)
                if recording:
                    from harness.record import explain
                    series = explain(agent, obs_t, action_t)
            action = action_t.float().cpu().numpy()
            for k, env in enumerate(envs):
                if done[k]:
                    continue
                # A diverged seed's NaN actions are replaced so its environment can finish.
                act = np.nan_to_num(action[k]).clip(-1, 1)
                if k in recording:
                    recording[k].act(act, {name: values[k] for name, values in series.items()})
                st = env.step(act)
                if k in recording:
                    recording[k].stepped(st.reward)
                out[k, ep, 0] += st.reward
                out[k, ep, 1] += discount * st.reward
                obs[k], done[k] = st.obs, st.last
            discount *= gamma
    return out


def evaluations_before(cfg: dict, step: int) -> int:
    """How many evaluations a run of `cfg` made before the one at `step`: `Evaluations.due`'s, at
    each multiple of `eval_every` (one of `action_repeat`, which the config checks) below `steps`,
    then one at the end."""
    return len(range(0, min(step, cfg["steps"]), cfg["eval_every"]))


def soft_return(rewards: np.ndarray, log_probs: np.ndarray, alpha: float, gamma: float) -> float:
    """What a soft critic's Q(s0, a0) estimates, measured on one episode of its policy:
    sum_t gamma^t r_t - alpha * sum_{t>=1} gamma^t log pi(a_t|s_t).

    The entropy bonus starts at t = 1: Q(s0, a0) is the value of a0 already taken. `log_probs[t]`
    is the log-probability of the action taken at step t.
    """
    discounts = gamma ** np.arange(len(rewards))
    return float(discounts @ rewards - alpha * (discounts[1:] @ log_probs[1:]))


def measure_soft_values(agent: SoftCritic, envs: list[Env], noise: list[torch.Generator], episodes: int,
                        gamma: float, cast) -> np.ndarray:
    """`[S, episodes, 5]` for a soft critic: Q(s0, a0) at a sampled a0, the soft return, the return,
    the discounted return and alpha, from episodes of the stochastic policy that critic evaluates,
    its noise from `noise` (the value_noise stream), so that training draws what it would without them."""
    s = len(envs)
    out = np.zeros((s, episodes, 5))
    alpha = agent.temperature().float().cpu().numpy()
    for ep in range(episodes):
        obs = np.stack([env.reset() for env in envs])
        rewards, log_probs = [[] for _ in envs], [[] for _ in envs]
        done = np.zeros(s, dtype=bool)
        first = True
        while not done.all():
            with cast:
                obs_t = torch.as_tensor(obs, device=agent.device)
                action_t, log_prob_t = agent.sample_with_log_prob(obs_t, noise)
                if first:
                    out[:, ep, 0] = agent.q_value(obs_t, action_t).float().cpu().numpy()
                    first = False
            action, log_prob = action_t.float().cpu().numpy(), log_prob_t.float().cpu().numpy()
            for k, env in enumerate(envs):
                if done[k]:
                    continue
                st = env.step(np.nan_to_num(action[k]).clip(-1, 1))
                rewards[k].append(st.reward)
                log_probs[k].append(log_prob[k])
                obs[k], done[k] = st.obs, st.last
        for k in range(s):
            r, lp = np.asarray(rewards[k]), np.asarray(log_probs[k])
            out[k, ep, 1] = soft_return(r, lp, float(alpha[k]), gamma)
            out[k, ep, 2] = r.sum()
            out[k, ep, 3] = soft_return(r, lp, 0.0, gamma)  # at alpha 0: the plain discounted return
            out[k, ep, 4] = alpha[k]
    return out


class Evaluations:
    """A group's evaluation environments (`eval_env`) and, for a soft critic, its value environments
    and noise (`value_env`, `value_noise`): when an evaluation is due, and the rows it adds."""

    def __init__(self, spec: GroupSpec, device: torch.device) -> None:
        self.spec, self.cfg = spec, spec.config
        cfg, seeds = self.cfg, spec.seeds
        self.envs = [make(spec.task, s, "eval_env", cfg["episode_steps"], cfg["action_repeat"]) for s in seeds]
        # The policy a soft critic evaluates plays on envs and noise of its own, so the evaluation's
        # episodes and training's random draws stay as they are without it.
        soft = spec.agent_spec.cls.soft_value and cfg["value_episodes"] > 0
        self.value_envs = [make(spec.task, s, "value_env", cfg["episode_steps"], cfg["action_repeat"])
                           for s in seeds] if soft else []
        self.value_noise = seeding.generators(seeds, "value_noise", device) if soft else []

    def due(self, step: int, evals: list[list[dict]]) -> bool:
        """Every `eval_every` steps and at the end, once per step: a resumed group may have evaluated
        at its step already (its last rows in `evals`, each seed's)."""
        cfg = self.cfg
        due = step % cfg["eval_every"] == 0 or step >= cfg["steps"]
        return due and not any(ev and ev[-1]["step"] == step for ev in evals)

    def records(self, step: int) -> bool:
        """Whether the evaluation at `step` is recorded: at the end, and at every `record_every`-th one."""
        cfg = self.cfg
        nth = step // cfg["eval_every"]
        return cfg["record"] and (step >= cfg["steps"] or (cfg["record_every"] and nth % cfg["record_every"] == 0))

    def run(self, agent: Agent, cast, step: int, failed: dict[int, dict], rows: dict[str, list[list[dict]]],
            clock: Callable[[], float], event: Callable[[str], None]) -> float:
        """Score the policy at `step` (recording it where due) and measure a soft critic's values;
        add every live seed's rows to `rows` (evals, values), timed by `clock`. Returns the mean
        return over live seeds."""
        cfg, spec = self.cfg, self.spec
        live = [k for k in range(len(spec.seeds)) if k not in failed]
        captures = rollouts.start(self.envs, live, spec, event) if self.records(step) else {}
        result = evaluate(agent, self.envs, cfg["eval_episodes"], cfg["gamma"], cast, captures)
        now = clock()
        for k in live:
            for ep in range(cfg["eval_episodes"]):
                rows["evals"][k].append({
                    "agent": spec.agent, "task": spec.task, "seed": spec.seeds[k], "step": step,
                    "episode": ep, "return": float(result[k, ep, 0]),
                    "discounted_return": float(result[k, ep, 1]), "q_initial": float(result[k, ep, 2]),
                    "wall_time_s": now,
                })
        rollouts.write(captures, result, spec, step, event)
        if self.value_envs:
            values = measure_soft_values(agent, self.value_envs, self.value_noise, cfg["value_episodes"],
                                         cfg["gamma"], cast)
            for k in live:
                for ep in range(cfg["value_episodes"]):
                    q, soft, ret, disc, alpha = map(float, values[k, ep])
                    rows["values"][k].append({
                        "agent": spec.agent, "task": spec.task, "seed": spec.seeds[k], "step": step,
                        "episode": ep, "q_initial": q, "soft_return": soft, "return": ret,
                        "discounted_return": disc, "alpha": alpha, "wall_time_s": now,
                    })
        return float(result[live, :, 0].mean()) if live else float("nan")

    def protocol(self) -> str:
        """The value measurement in words, for config.json's protocol."""
        if not self.value_envs:
            return "none: the critic's value is the deterministic policy's discounted return (evals.parquet)"
        return (f"{self.cfg['value_episodes']} episodes of the stochastic policy per evaluation, on the value_env "
                "and value_noise streams: the soft critic's Q(s0, a0) against their Monte Carlo soft return (values.parquet)")
