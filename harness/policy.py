"""Saved policies: one seed's weights out of its run group's agent, as the agent gives them.

A run keeps `policy/step_<N>.pt` files (checkpoint format: checksummed, weights only, actor and
critic); an export keeps the final one's actor as `policy/step_<N>.safetensors`
(harness/policyfile.py). Either loads into a single-seed agent of the run's configuration, for
recordings, evaluations and later inspection.
"""

import re
import warnings
from collections.abc import Collection
from pathlib import Path

import torch

from agents import AGENTS, AgentSpec
from agents.protocol import Agent
from harness import checkpoint, config, policyfile, registry, seeding, store
from harness.env import make
from harness.errors import UserError
from harness.group import GroupSpec


def save(path: Path, agent: Agent, lane: int) -> None:
    checkpoint.write_file(path, agent.policy_state(lane))


def save_group(spec: GroupSpec, agent: Agent, step: int, failed: Collection[int]) -> None:
    """Each seed's policy at `step` into its run folder, but a failed seed's (`failed`: its lanes),
    whose weights need not be finite."""
    for k, seed in enumerate(spec.seeds):
        if k not in failed:
            save(store.policy_path(spec.run_dir(seed), step), agent, k)


def agent_of(run: Path, name: str, code: dict[str, AgentSpec]) -> AgentSpec:
    """The agent a run names: a built-in one, or one of `code`, the outside agents the user named
    (by the run's name, or by another that resolves to the class of that name). A run's config.json
    never chooses code to import: results folders come from elsewhere."""
    if name in AGENTS:
        return AGENTS[name]
    for given, spec in code.items():
        if registry.canonical(name) in (registry.canonical(given), registry.name_of(spec.cls)):
            return spec
    raise UserError(f"{run} is a run of agent {name!r}, which is not built in, and the harness imports no code a "
                    f"results folder names; if you trust that code, allow it with --agent-code {name}")


def load(run: Path, step: int | None = None, device: str = "cpu",
         code: dict[str, AgentSpec] | None = None) -> tuple[Agent, int]:
    """A single-seed agent holding the policy a run saved at `step` (default: the latest); an
    outside agent's class must be among `code` (see `agent_of`)."""
    meta = store.read_config(run)
    saved = store.policy_steps(run)
    if meta is None or not saved:
        raise UserError(f"no saved policy under {run}")
    step = saved[-1] if step is None else step
    if step not in saved:
        raise UserError(f"no policy saved at step {step} in {run}; saved steps: {', '.join(map(str, saved))}")
    path = store.policy_file(run, step)
    exported = path.suffix == policyfile.SUFFIX
    state = None if exported else checkpoint.read_file(path)
    if not exported and state is None:
        raise UserError(f"policy file for step {step} in {run} is unreadable")
    where = str(run / "config.json")
    base = str(meta.get("base_agent", meta.get("agent")))  # a suite's variant is its base agent, configured
    spec = agent_of(run, base, code or {})
    cfg = config.resolve(base, [(where, meta["config"])], spec)  # every key and bound checked
    try:
        env = make(meta["task"], 0, "eval_env", cfg["episode_steps"], cfg["action_repeat"])  # for its sizes only
        seeds = [meta["seed"]]  # unused generators: the weights are loaded, the policy acts deterministically
        agent = spec.cls(*seeding.agent_streams(seeds), env.obs_dim, env.act_dim, cfg, torch.device(device))
        if exported:  # the actor only: the critic keeps the fresh agent's initial weights
            state = policyfile.read(path, meta, step, env.obs_dim, env.act_dim, agent.policy_state(0))
        agent.load_policy_state(state)
    except (KeyError, TypeError, RuntimeError) as e:
        raise UserError(f"{path} does not fit {where}: {misfit(e)}") from None
    if not all(torch.isfinite(t).all() for t in tensors(state)):
        # No policy the harness saves holds one: a seed whose weights stop being finite fails first.
        raise UserError(f"{path} holds weights that are not finite; no run of the harness saves such a policy")
    return agent, step


# torch's line for one tensor of a state_dict whose shape differs from the module's
SIZE_MISMATCH = re.compile(r"size mismatch for (\S+): copying a param with shape torch\.Size\((\[[^\]]*\])\) from "
                           r"checkpoint, the shape in current model is torch\.Size\((\[[^\]]*\])\)\.?")
MISFIT_CHARS = 400  # of the keys and shapes that differ: the first few tell what is wrong


def misfit(error: Exception) -> str:
    """Why a policy's state does not load, in one line. torch names what differs (keys missing or
    unexpected, shapes) only on the lines after its first, "Error(s) in loading state_dict for Actor:"."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    if not lines:
        return type(error).__name__
    details = "; ".join(SIZE_MISMATCH.sub(r"\1 is \2 in the file and \3 for the config", line).rstrip(".")
                        for line in lines[1:])
    text = f"{lines[0].rstrip(':')}: {details}" if details else lines[0]
    return text if len(text) <= MISFIT_CHARS else text[:MISFIT_CHARS] + " ..."


def tensors(state: object) -> list[torch.Tensor]:
    """The floating-point tensors anywhere in a policy's state (nested dicts and lists)."""
    if isinstance(state, torch.Tensor):
        return [state] if state.is_floating_point() else []
    if isinstance(state, dict):
        state = list(state.values())
    return [t for item in state for t in tensors(item)] if isinstance(state, (list, tuple)) else []


def critic_saved(run: Path, step: int) -> bool:
    """Whether the policy `run` saved at `step` holds its critic (a run's own file) or the actor only
    (an export's): without it the agent's Q values, and series that read them, mean nothing."""
    return store.policy_file(run, step).suffix != policyfile.SUFFIX


def export(run: Path, target: Path, code: dict[str, AgentSpec] | None = None) -> Path | None:
    """Write `run`'s final policy into `target`, its exported copy, as the actor only (harness/policyfile.py);
    None where the run saved none, or (with a warning) where it cannot be read. An outside agent's
    class must be among `code` (see `agent_of`)."""
    if not store.policy_steps(run):
        return None
    try:
        agent, step = load(run, code=code)
    except UserError as e:
        warnings.warn(f"{e}; its policy is left out of the export", stacklevel=2)
        return None
    actor = agent.policy_state(0).get("actor")
    if actor is None:
        warnings.warn(f"{run}: its agent's policy_state has no 'actor'; its policy is left out of the export",
                      stacklevel=2)
        return None
    meta = store.read_config(run)
    env = make(meta["task"], 0, "eval_env", meta["config"]["episode_steps"], meta["config"]["action_repeat"])
    path = store.policy_path(target, step, policyfile.SUFFIX)
    policyfile.write(path, actor, meta, step, env.obs_dim, env.act_dim)
    return path
