"""`harness check-agent`: whether an agent keeps what docs/agents.md says every agent must, tried
on a small task in a minute or two, each property passed or failed with its first difference.

- shapes: each member the harness calls takes and returns the documented shapes (`[S, ...]`),
  actions lie in [-1, 1], and one seed's policy file acts as that seed did in its group;
- finite: training fails no seed as diverged (non-finite metrics, actions or weights);
- alone and in a group: a seed trained alone gives the numbers, bit for bit, that it gives as
  the second lane of a group;
- stop and resume: a group stopped at a checkpoint and resumed from it (what a kill resumes from)
  gives the numbers of one that ran straight through.
"""

import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from agents import AgentSpec
from harness import config, registry, runstate, seeding, store, verify
from harness.env import make
from harness.loop import GroupSpec, Progress, train_group
from harness.suite import spelled

TASK = "reacher-easy"  # two action dimensions, so that an `[S]` where `[S, A]` is due shows
SEEDS = [0, 1]
# Short, with updates on both sides of the checkpoint at STOP that a stopped group resumes from.
LOOP = {"steps": 100, "eval_every": 50, "eval_episodes": 1, "episode_steps": 25, "init_steps": 25,
        "batch_size": 16, "replay_size": 100, "checkpoint_every": 0, "value_episodes": 1, "record": False,
        "precision": "fp32"}
STOP = 50
SMALL = {"hidden": 16}  # set where the agent has the key
FILES = ("evals", "train", "values")


@dataclass(frozen=True)
class Result:
    """One property's outcome."""

    name: str
    passed: bool
    detail: str  # the first difference where it failed, else what was tried


class Differs(Exception):
    """The first way an agent differs from what docs/agents.md says."""


def check(name: str, task: str = TASK, say: Callable[[str], None] = lambda line: None) -> list[Result]:
    """Every property of the agent `name`, in the order of the module's docstring."""
    spec = registry.lookup(name)
    cfg = configuration(name, spec)
    shown = registry.reported(name)
    say(f"shapes: building {shown} for {task} with seeds {SEEDS}")
    results = [shapes(spec, cfg, task)]
    with tempfile.TemporaryDirectory(prefix="harness-check-agent-") as tmp:
        root = Path(tmp)
        trained = {}
        for folder, seeds, stop in (("group", SEEDS, None), ("alone", SEEDS[1:], None), ("resumed", SEEDS, STOP)):
            what = f"stopped at step {stop} and resumed" if stop else "straight through"
            say(f"training seed{'s' if len(seeds) > 1 else ''} {','.join(map(str, seeds))} of {shown} on {task} for "
                f"{cfg['steps']} steps, {what}")
            trained[folder] = train(root / folder, name, task, seeds, cfg, stop)
        results.append(finite(trained))
        results.append(same("alone and in a group", trained["group"], trained["alone"], SEEDS[1:], "in the group",
                            "alone", cfg["steps"]))
        results.append(same("stop and resume", trained["group"], trained["resumed"], SEEDS, "straight through",
                            "resumed", cfg["steps"]))
    return results


def configuration(name: str, spec: AgentSpec) -> dict:
    """The agent's defaults with LOOP's settings, and SMALL's where it has the key."""
    settings = {**LOOP, **{key: value for key, value in SMALL.items() if key in spec.params}}
    return config.resolve(name, [("check-agent", settings)], spec)


def train(root: Path, name: str, task: str, seeds: list[int], cfg: dict, stop: int | None) -> GroupSpec | str:
    """A group trained under `root` (with `stop`: stopped at its first checkpoint from that step
    on, then resumed), or what the agent's code raised."""
    agent, base = spelled(name)
    spec = GroupSpec("check", agent, task, seeds, cfg, root, base=base if agent != base else "")
    reached = [0]

    def report(p: Progress) -> None:
        reached[0] = max(reached[0], p.step)

    try:
        if stop is not None and train_group(spec, report, lambda: reached[0] >= stop):
            return f"the group ran to its end without stopping at step {stop}"
        train_group(spec, report)
    except Exception as e:
        return f"training raised {registry.why(e)}"
    return spec


def finite(trained: dict[str, GroupSpec | str]) -> Result:
    """Whether every seed of the trained groups is done: the loop fails a seed as diverged where
    its metrics, actions or weights are not finite."""
    for spec in trained.values():
        if isinstance(spec, str):
            return Result("finite", False, spec)
        for seed in spec.seeds:
            status = runstate.read(spec.run_dir(seed))
            if status["state"] != "done":
                return Result("finite", False, f"seed {seed}: {status['state']}, {status.get('reason', '')}")
    return Result("finite", True, f"no seed diverged in {len(trained)} groups")


def same(name: str, a: GroupSpec | str, b: GroupSpec | str, seeds: list[int], a_is: str, b_is: str,
         steps: int) -> Result:
    """Whether seeds' evaluation, training and value rows are bit for bit the same in two groups; where
    not, the difference at the earliest step."""
    for spec in (a, b):
        if isinstance(spec, str):
            return Result(name, False, spec)
    found = [difference for seed in seeds for kind in FILES
             if (difference := first_difference(a.run_dir(seed), b.run_dir(seed), kind, steps, a_is, b_is))]
    if found:
        return Result(name, False, min(found, key=lambda d: d[0])[1])
    return Result(name, True, f"seed{'s' if len(seeds) > 1 else ''} {','.join(map(str, seeds))}: evaluations, "
                              "training and values bit for bit the same")


def first_difference(a: Path, b: Path, kind: str, steps: int, a_is: str, b_is: str) -> tuple[int, str] | None:
    """The first row of two runs' `kind` files that differs, as (step, what differs), or None."""
    ours, theirs = a / f"{kind}.parquet", b / f"{kind}.parquet"
    seed = store.run_id(a)[2]
    if not ours.exists() and not theirs.exists():
        return None
    if not (ours.exists() and theirs.exists()):
        return 0, f"seed {seed}: only the run {a_is if ours.exists() else b_is} wrote {kind}.parquet"
    x, y = verify.read_rows(ours, steps), verify.read_rows(theirs, steps)
    found = verify.differing(x, y)
    if isinstance(found, verify.Unpaired):
        return found.step, f"seed {seed}, {kind}.parquet: the rows do not pair up from step {found.step}, episode " \
                           f"{found.episode}"
    mask, columns = found
    if not mask.any():
        return None
    i = int(mask.nonzero()[0][0])
    column = next(c for c in columns if verify.bits(x[c].iloc[[i]])[0] != verify.bits(y[c].iloc[[i]])[0])
    step = int(x["step"].iloc[i])
    return step, (f"seed {seed}, {kind}.parquet, step {step}, episode {int(x['episode'].iloc[i])}, {column}: "
                  f"{float(x[column].iloc[i])!r} {a_is}, {float(y[column].iloc[i])!r} {b_is}")


def tensor(what: str, value: object, shape: tuple[int, ...]) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise Differs(f"{what} gave a {type(value).__name__}, not a tensor {list(shape)}")
    if tuple(value.shape) != shape:
        raise Differs(f"{what} gave shape {list(value.shape)}, not {list(shape)}")
    return value


def named(what: str, value: object, shape: tuple[int, ...]) -> None:
    """A dict of tensors by name, each of `shape`."""
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise Differs(f"{what} gave a {type(value).__name__}, not a dict of tensors by name")
    for key, v in value.items():
        tensor(f"{what}[{key!r}]", v, shape)


def call(what: str, method: Callable, *args: object) -> object:
    try:
        return method(*args)
    except Exception as e:
        raise Differs(f"{what} raised {registry.why(e)}") from None


def shapes(spec: AgentSpec, cfg: dict, task: str) -> Result:
    """The agent's members called as the harness calls them, on random inputs of the task's sizes
    (its env is built for those sizes only)."""
    env = make(task, 0, "eval_env", cfg["episode_steps"], cfg["action_repeat"])
    s, b, o, a = len(SEEDS), cfg["batch_size"], env.obs_dim, env.act_dim
    cpu = torch.device("cpu")
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(s, o, generator=g)
    try:
        agent = call("__init__", spec.cls, *seeding.agent_streams(SEEDS), o, a, cfg, cpu)
        for explore in (True, False):
            what = f"act(obs {[s, o]}, explore={explore})"
            action = tensor(what, call(what, agent.act, obs, explore), (s, a))
            if not (action.abs() <= 1).all():
                raise Differs(f"{what} gave actions outside [-1, 1]: {action.tolist()}")
        tensor("q_value(obs, action)", call("q_value", agent.q_value, obs, action), (s,))
        batch = {"obs": torch.randn(s, b, o, generator=g), "action": torch.rand(s, b, a, generator=g) * 2 - 1,
                 "reward": torch.rand(s, b, generator=g), "next_obs": torch.randn(s, b, o, generator=g),
                 "not_done": torch.ones(s, b)}
        metrics = call("update(batch)", agent.update, batch)
        named("update(batch)", metrics, (s,))
        ok = tensor("finite()", call("finite", agent.finite), (s,))
        if ok.dtype != torch.bool:
            raise Differs(f"finite() gave {ok.dtype}, not booleans")
        named("explain(obs, action)", call("explain", agent.explain, obs, action), (s,))
        if not isinstance(call("parts", agent.parts), dict):
            raise Differs("parts() gave no dict")
        if spec.cls.soft_value:
            noise = seeding.generators(SEEDS, "value_noise")
            sample = call("sample_with_log_prob", agent.sample_with_log_prob, obs, noise)
            if not isinstance(sample, tuple) or len(sample) != 2:
                raise Differs("sample_with_log_prob(obs, generators) gave no pair (action, log_prob)")
            tensor("sample_with_log_prob(obs, generators)[0]", sample[0], (s, a))
            tensor("sample_with_log_prob(obs, generators)[1]", sample[1], (s,))
            tensor("temperature()", call("temperature", agent.temperature), (s,))
        one = call("__init__ of a one-seed agent", spec.cls, *seeding.agent_streams(SEEDS[1:]), o, a, cfg, cpu)
        state = call("policy_state(1)", agent.policy_state, 1)
        call("load_policy_state(policy_state(1))", one.load_policy_state, state)
        alone = tensor("act of the one-seed agent", call("act", one.act, obs[1:], False), (1, a))
        group = agent.act(obs, False)[1:]
        # Bit for bit, a NaN the same as the same NaN.
        if alone.detach().cpu().numpy().tobytes() != group.detach().cpu().numpy().tobytes():
            raise Differs("the one-seed agent loaded from policy_state(1) does not act as seed 1 of the group: "
                          f"{alone.tolist()} for {group.tolist()}")
    except Differs as e:
        return Result("shapes", False, str(e))
    return Result("shapes", True, f"every member on S={s} seeds, B={b}, obs {o}, actions {a}; policy_state of "
                                  "seed 1 acts as seed 1")
