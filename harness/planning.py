"""Plan a suite into run groups: which runs still need training (refusing to mix
configurations), which finished groups left checkpoints behind, and the locks that make the
planned runs this process's. Both executors run what this plans."""

import shutil
from dataclasses import dataclass, field
from pathlib import Path

from harness import agentcode, checkpoint, lock, precision, runstate, store
from harness.config import config_hash
from harness.errors import UserError
from harness.loop import GroupSpec
from harness.suite import Suite


@dataclass
class Plan:
    groups: list[GroupSpec]
    skipped: list[str] = field(default_factory=list)  # "agent/task/seed=s: why"


def config_diff(old: dict, new: dict) -> str:
    keys = sorted(set(old) | set(new))
    return ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in keys if old.get(k) != new.get(k))


def refusal(mixed: list[tuple[Path, str, str]]) -> UserError:
    """One line for the runs (folder, name, what changed) that hold results of another configuration."""
    changes = {changed for _, _, changed in mixed}
    more = f"; and {len(mixed) - 3} more" if len(mixed) > 3 else ""
    if len(mixed) == 1:
        run, _, changed = mixed[0]
        said = f"{run} holds results of a different configuration ({changed})"
    elif len(changes) == 1:  # one change said once: a results folder of an older harness
        said = (f"{len(mixed)} runs under {mixed[0][0].parents[3]} hold results of a different configuration "
                f"({changes.pop()}): {', '.join(name for _, name, _ in mixed[:3])}{more}")
    else:
        shown = "; ".join(f"{name} ({changed})" for _, name, changed in mixed[:3])
        said = f"{len(mixed)} runs under {mixed[0][0].parents[3]} hold results of a different configuration: {shown}{more}"
    return UserError(f"{said}; use --force to replace them or --out for a new results folder")


def plan(suite: Suite, seeds: list[int], agents: list[str], tasks: list[str], overrides: dict,
         root: Path, force: bool, retry_failed: bool, device: str) -> Plan:
    """Which seeds of which (agent, task) still need training; refuse to mix configurations.

    Done runs are skipped, and so are failed ones unless `retry_failed` (which trains only
    those); runs another live process holds the lock of are left to it. A run of another
    configuration, its hyperparameters or its agent's code (`agentcode`), is refused unless `force`.
    """
    store.check_tree(Path(root) / suite.name)
    groups, skipped, mixed = [], [], []
    for agent in agents:
        code = agentcode.identity(suite.base(agent))
        for task in tasks:
            # Here, where the device is known and before any hash is taken: stored configurations,
            # their hashes and the loop see fp32 or bf16, never auto.
            cfg = precision.concrete(suite.config(agent, task, overrides), device)
            precision.warn_if_emulated(cfg["precision"], device)
            todo = []
            for seed in seeds:
                run = store.run_dir(root, suite.name, agent, task, seed)
                name = f"{agent}/{task}/seed={seed}"
                try:
                    old = store.read_config(run)
                except UserError as e:
                    if not force:
                        raise UserError(f"{e}; use --force to replace the run") from None
                    old = None
                state = runstate.state(run)
                if old is not None and not force:
                    changed = ", ".join(filter(None, (
                        config_diff(old["config"], cfg) if old.get("config_hash") != config_hash(cfg) else "",
                        agentcode.difference(old.get("agent_code"), code))))
                    if changed:
                        mixed.append((run, name, changed))
                        continue
                owner = lock.holder(run)
                if owner is not None:
                    skipped.append(f"{name}: being trained by pid {owner['pid']} on {owner['host']}")
                elif force:
                    todo.append(seed)
                elif state == "done":
                    skipped.append(f"{name}: done")
                elif state == "failed" and not retry_failed:
                    skipped.append(f"{name}: failed (use --retry-failed)")
                elif state == "failed" or not retry_failed:
                    todo.append(seed)
                else:
                    skipped.append(f"{name}: {state}, not failed (--retry-failed trains only failed runs)")
            if todo:
                groups.append(GroupSpec(suite.name, agent, task, todo, cfg, root, device,
                                        suite.base(agent) if agent != suite.base(agent) else "",
                                        suite.overrides(agent)))
    if mixed:
        raise refusal(mixed)
    return Plan(groups, skipped)


def sweep_checkpoints(root: Path, suite: str, agents: list[str], tasks: list[str]) -> list[Path]:
    """Remove checkpoints left behind by groups whose runs are all done and free: a kill during a
    finished group's clean-up can leave one (or a torn `.prev`), and no later run would train it."""
    removed = []
    for agent in agents:
        for task in tasks:
            for path, seeds in store.group_checkpoints(root, suite, agent, task):
                runs = [store.run_dir(root, suite, agent, task, s) for s in seeds]
                if all(runstate.state(r) == "done" and lock.holder(r) is None for r in runs):
                    shutil.rmtree(path, ignore_errors=True)
                    removed.append(path)
    return removed


def prepare(groups: list[GroupSpec], force: bool) -> list[Path]:
    """Lock every planned run, clear forced ones and mark them pending; returns the locked runs."""
    locked = []
    for g in groups:
        for seed in g.seeds:
            run = g.run_dir(seed)
            try:
                owner = lock.acquire(run)
                if owner is not None:
                    raise UserError(f"{run} was just taken by pid {owner['pid']} on {owner['host']}")
                locked.append(run)
                if force:
                    for child in run.iterdir():
                        if child.is_dir():
                            shutil.rmtree(child)
                        elif child.name not in (lock.NAME, lock.GUARD):
                            child.unlink()
                    checkpoint.remove(g.checkpoint_path)
                runstate.queue(run)
            except OSError as e:
                for r in locked:
                    lock.release(r)
                raise UserError(f"cannot write results under {run}: {e.strerror}") from None
    return locked
