"""Saved policies: one seed's actor and critic, cut out of its run group's stacked weights.

A run keeps `policy/step_<N>.pt` files (checkpoint format: checksummed, weights only) that load
into a single-seed agent of the run's configuration, for recordings and later inspection.
"""

from pathlib import Path

import torch

from agents import AGENTS
from harness import checkpoint, config, seeding, store
from harness.env import Env
from harness.errors import UserError


def lane_slice(state: dict[str, torch.Tensor], lane: int, lanes: int) -> dict[str, torch.Tensor]:
    """One seed's share of a stacked state dict: every tensor's first dimension is S * m."""
    out = {}
    for key, value in state.items():
        m = value.shape[0] // lanes
        out[key] = value[lane * m:(lane + 1) * m].clone()
    return out


def save(path: Path, agent, lane: int, lanes: int) -> None:
    checkpoint.write_file(path, {
        "actor": lane_slice(agent.actor.state_dict(), lane, lanes),
        "critic": lane_slice(agent.critic.state_dict(), lane, lanes),
    })


def steps(run: Path) -> list[int]:
    """Steps at which `run` saved a policy, ascending."""
    return sorted(int(p.stem.removeprefix("step_")) for p in (run / "policy").glob("step_*.pt"))


def load(run: Path, step: int | None = None, device: str = "cpu"):
    """A single-seed agent holding the policy a run saved at `step` (default: the latest)."""
    meta = store.read_config(run)
    saved = steps(run)
    if meta is None or not saved:
        raise UserError(f"no saved policy under {run}")
    step = saved[-1] if step is None else step
    if step not in saved:
        raise UserError(f"no policy saved at step {step} in {run}; saved steps: {', '.join(map(str, saved))}")
    state = checkpoint.read_file(run / "policy" / f"step_{step}.pt")
    if state is None:
        raise UserError(f"policy file for step {step} in {run} is unreadable")
    where = str(run / "config.json")
    base = str(meta.get("base_agent", meta.get("agent")))  # a suite's variant is its base agent, configured
    cfg = config.resolve(base, [(where, meta["config"])])  # every key and bound checked
    try:
        env = Env(meta["task"], 0, cfg["episode_steps"], cfg["action_repeat"])  # for its sizes only
        seeds = [meta["seed"]]  # unused generators: the weights are loaded, the policy acts deterministically
        agent = AGENTS[base].cls(*seeding.agent_streams(seeds), env.obs_dim, env.act_dim, cfg,
                                          torch.device(device))
        agent.actor.load_state_dict(state["actor"])
        agent.critic.load_state_dict(state["critic"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise UserError(f"{run / 'policy' / f'step_{step}.pt'} does not fit {where}: {e}".splitlines()[0]) from None
    return agent, step
