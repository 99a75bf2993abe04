"""A group's checkpoint: what it holds of the loop's state, writing it, and taking it back only where
it agrees with the group and with its runs' parquet files.

A checkpoint is written only where every seed is between episodes, so it holds no environment's
episode, only each environment's random generator: a resumed group replays the same episodes.
"""

import math
from typing import TYPE_CHECKING

import pyarrow as pa

from harness import checkpoint, store
from harness.errors import UserError
from harness.group import GroupSpec

if TYPE_CHECKING:
    from harness.loop import RunGroup

# Raised whenever what a checkpoint holds changes; a checkpoint of another format is skipped, never misread.
CHECKPOINT_FORMAT = 4


def save(group: "RunGroup") -> None:
    evaluations, rows = group.evaluations, group.files.rows
    checkpoint.save(group.spec.checkpoint_path, {
        "format": CHECKPOINT_FORMAT, "config_hash": group.hash, "step": group.step, "episodes": group.episodes,
        "elapsed": group.wall_time(), "failed": group.failed,
        "agent": checkpoint.capture(group.agent.parts()), "replay": group.replay.state(),
        "explore_gens": [g.get_state() for g in group.explore_gens],
        "env_rng": [env.rng_state() for env in group.envs],
        "eval_env_rng": [env.rng_state() for env in evaluations.envs],
        "value_env_rng": [env.rng_state() for env in evaluations.value_envs],
        "value_noise": [g.get_state() for g in evaluations.value_noise],
        "evals": rows["evals"], "train": rows["train"], "values": rows["values"],
    }, group.replay.arrays())


def load(group: "RunGroup") -> bool:
    """Put the state of the group's checkpoint into `group`, where it has one of this configuration
    (of another, it says so and starts afresh); a ValueError, or another error `train_group` catches,
    where the checkpoint's content disagrees with the group (`check_saved`, and the shapes restoring checks)."""
    spec = group.spec
    found = checkpoint.load(spec.checkpoint_path)
    if found is None:
        return False
    saved, arrays = found
    if not isinstance(saved, dict):
        raise ValueError(f"its state is a {type(saved).__name__}, not a dict")
    if saved.get("config_hash") != group.hash:
        group.event(f"warning: checkpoint {spec.checkpoint_path} is of another configuration than this group's; "
                    "ignoring it and starting from step 0")
        return False
    if saved.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"{spec.checkpoint_path} was written by an older harness (checkpoint format "
                        f"{saved.get('format', 1)}, this one reads {CHECKPOINT_FORMAT}); resume it with the commit "
                        "named in its runs' config.json, or use --force to start over")
    check_saved(group, saved)
    evaluations = group.evaluations
    checkpoint.restore(group.agent.parts(), saved["agent"])
    group.replay.load(saved["replay"], arrays)
    for g, s in zip(group.explore_gens, saved["explore_gens"]):
        g.set_state(s)
    for env, s in zip(group.envs, saved["env_rng"]):
        env.set_rng_state(s)
    for env, s in zip(evaluations.envs, saved["eval_env_rng"]):
        env.set_rng_state(s)
    for env, s in zip(evaluations.value_envs, saved["value_env_rng"]):
        env.set_rng_state(s)
    for g, s in zip(evaluations.value_noise, saved["value_noise"]):
        g.set_state(s)
    group.step, group.episodes, group.elapsed = saved["step"], saved["episodes"], saved["elapsed"]
    group.failed = saved["failed"]
    for kind in group.files.rows:
        group.files.rows[kind] = saved[kind]
    return True


def check_saved(group: "RunGroup", saved: dict) -> None:
    """Raise a ValueError saying where a checkpoint's plain data disagrees with `group`: a step
    outside 0..steps, or other than where every live seed's last training episode ended; per-seed
    state for another number of seeds; rows of another run, out of order, or other than its runs'
    parquet files hold up to that step (those files lag the checkpoint at most, never differ)."""
    n, steps, step = group.n, group.cfg["steps"], saved.get("step")
    if not store.whole(step) or step > steps:
        raise ValueError(f"step {step!r} is outside 0..{steps}")
    evaluations = group.evaluations
    per_seed = {"episodes": n, "evals": n, "train": n, "values": n, "explore_gens": n, "env_rng": n,
                "eval_env_rng": n, "value_env_rng": len(evaluations.value_envs),
                "value_noise": len(evaluations.value_noise)}
    for key, length in per_seed.items():
        if not isinstance(saved.get(key), list) or len(saved[key]) != length:
            raise ValueError(f"{key} must be a list of {length}, one per seed")
    elapsed, failed = saved.get("elapsed"), saved.get("failed")
    if not isinstance(elapsed, (int, float)) or isinstance(elapsed, bool) or not 0 <= elapsed < math.inf:
        raise ValueError(f"elapsed must be a number of seconds, got {elapsed!r}")
    if not isinstance(failed, dict) or not all(
            store.whole(lane) and lane < n and isinstance(f, dict) and store.whole(f.get("step"))
            and f["step"] <= step and isinstance(f.get("reason"), str) for lane, f in failed.items()):
        raise ValueError(f"failed must map seed lanes 0..{n - 1} to a step up to {step} and a reason")
    for lane, seed in enumerate(group.spec.seeds):
        for kind in group.files.schemas:
            rows = saved[kind][lane]
            listed = rows if isinstance(rows, list) and all(isinstance(r, dict) for r in rows) else []
            check_rows(rows, kind, group.files.schema(kind, listed), group.spec, seed, step)
        train, episodes = saved["train"][lane], saved["episodes"][lane]
        ended = train[-1]["step"] if train else 0
        if lane not in failed and ended != step:
            raise ValueError(f"step {step} is not where the last training episode of seed {seed} ended, {ended}")
        if episodes != len(train):
            raise ValueError(f"episodes of seed {seed}, {episodes!r}, is not its {len(train)} training episodes")


def check_rows(rows: object, kind: str, schema: pa.Schema, spec: GroupSpec, seed: int, step: int) -> None:
    """Raise a ValueError where a checkpoint's `kind` rows (evals, train, values) of one seed are not
    that run's rows at steps 0..`step` in order, or differ from those its parquet file (of `schema`)
    holds up to `step`."""
    where = f"{kind} of seed {seed}"
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ValueError(f"{where} must be a list of rows")
    try:
        frame = pa.Table.from_pylist([{f.name: r.get(f.name) for f in schema} for r in rows], schema=schema).to_pandas()
    except pa.ArrowException as e:
        raise ValueError(f"{where}: {str(e).splitlines()[0]}") from None
    if not ((frame["agent"] == spec.agent) & (frame["task"] == spec.task) & (frame["seed"] == seed)).all():
        raise ValueError(f"{where} hold a row of another run")
    if not (frame["step"].between(0, step).all() and frame["step"].is_monotonic_increasing):
        raise ValueError(f"{where} are not in order of steps up to {step}")
    path = spec.run_dir(seed) / f"{kind}.parquet"
    if not path.exists():
        return
    try:
        stored = store.read_rows(path, schema)
    except ValueError:
        return  # the resume writes it anew from the checkpoint
    stored = stored[stored["step"] <= step].reset_index(drop=True)
    if not stored.equals(frame.iloc[:len(stored)].reset_index(drop=True)):
        raise ValueError(f"{where} disagree with {path.name}")
