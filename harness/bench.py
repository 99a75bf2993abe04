"""`harness bench`: environment steps/s of our SAC against its peers, measured in one run.

The peers are Stable-Baselines3's SAC and SBX's (SB3's algorithms in JAX, jit-compiled: the
fastest SAC a user would pick instead). Every side trains SAC with the same networks (2x256),
batch (256) and one update per environment step, on the same task, each measurement in a fresh
process pinned to one core, so JAX's and torch's thread pools cannot borrow a second core and
one side's state cannot slow the next. The sides alternate within each round, so that a noisy
machine slows them alike. Our figure comes from the real training loop (per-episode steps/s in
train.parquet), after a random-action episode that no side times.
"""

import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from harness import workdir
from harness.config import resolve
from harness.errors import UserError
from harness.loop import GroupSpec, RunGroup

INIT = 1000  # one random-action episode before timing; peers start updating 100 steps before its end
PEER_WARMUP = 100  # untimed updates on the peers' side, so SBX compiles its update before the clock starts
PEERS = ("sb3", "sbx")
PEER_NAMES = {"sb3": "Stable-Baselines3 SAC, 1 seed", "sbx": "SBX SAC (JAX), 1 seed"}


def ours(task: str, seeds: int, steps: int, precision: str, root: Path) -> dict:
    """Steps/s of an S-seed group (summed over seeds), ms per update, and the share of the loop's
    time spent outside the updates (environment, replay, acting, logging)."""
    cfg = resolve("sac", [("bench", {
        "steps": INIT + steps, "init_steps": INIT, "eval_every": INIT + steps, "eval_episodes": 1,
        "value_episodes": 0, "replay_size": INIT + steps, "precision": precision, "record": False})])
    group = RunGroup(GroupSpec("bench", "sac", task, list(range(seeds)), cfg, root), lambda p: None)
    update, update_seconds = group.agent.update, 0.0

    def timed_update(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        nonlocal update_seconds
        began = time.perf_counter()
        metrics = update(batch)
        update_seconds += time.perf_counter() - began
        return metrics

    group.agent.update = timed_update  # timed from here: the loop itself keeps no timings
    group.train_loop(lambda: False)
    timed = [row for row in group.files.rows["train"][0] if row["step"] > INIT]
    per_seed = float(np.mean([row["steps_per_s"] for row in timed]))
    loop_seconds = sum(row["length"] / row["steps_per_s"] for row in timed)
    updates = steps * cfg["updates_per_step"]
    return {"steps_per_s": per_seed * seeds, "update_ms": update_seconds / updates * 1e3,
            "overhead": 1.0 - update_seconds / loop_seconds}


def peer(name: str, task: str, steps: int) -> dict:
    """Steps/s of SB3's or SBX's SAC through shimmy's dm_control wrapper, with our settings."""
    from harness.dmc import split_task, suite  # first: it sets MUJOCO_GL before shimmy imports dm_control

    try:
        import gymnasium as gym
        from shimmy.dm_control_compatibility import DmControlCompatibilityV0
        if name == "sbx":
            from sbx import SAC
        else:
            from stable_baselines3 import SAC
    except ImportError:
        raise UserError("harness bench needs the bench extra: pip install -e '.[bench]'") from None

    domain, task_name = split_task(task)
    env = gym.wrappers.FlattenObservation(
        DmControlCompatibilityV0(suite().load(domain, task_name, task_kwargs={"random": 0})))
    device = {} if name == "sbx" else {"device": "cpu"}
    model = SAC("MlpPolicy", env, learning_rate=3e-4, buffer_size=INIT + steps,
                learning_starts=INIT - PEER_WARMUP, batch_size=256, tau=0.005, gamma=0.99, train_freq=1,
                gradient_steps=1, policy_kwargs={"net_arch": [256, 256]}, seed=0, **device)
    model.learn(INIT)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return {"steps_per_s": steps / (time.perf_counter() - start)}


def ours_fresh(task: str, seeds: int, steps: int, precision: str) -> dict:
    """`ours` in a temporary folder."""
    with tempfile.TemporaryDirectory() as tmp:
        return ours(task, seeds, steps, precision, Path(tmp))


def _pinned(core: int, fn: Callable, args: tuple):
    """Runs in a fresh process: pin all its threads to `core` (threads started later inherit
    that), then call `fn`."""
    for thread in os.listdir("/proc/self/task"):
        os.sched_setaffinity(int(thread), {core})
    os.environ["JAX_PLATFORMS"] = "cpu"  # before jax is imported: no probing for accelerators
    torch.set_num_threads(1)
    return fn(*args)


def measure(core: int, fn: Callable, *args):
    """`fn(*args)` in its own process on one core (see the module docstring)."""
    workdir.spawn_safely()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(_pinned, core, fn, args).result()


def run(task: str, steps: int, seeds: list[int], precisions: list[str], rounds: int, print_row) -> list[dict]:
    """Alternate SB3, SBX and our groups of each size and precision, `rounds` times.

    Every measurement runs on the same core: the lowest one this process may use.
    """
    if steps < 1000 or steps % 1000:
        raise UserError(f"--steps must be a positive multiple of 1000 (whole episodes), got {steps}")
    core = min(os.sched_getaffinity(0))
    cases = [(s, p) for s in seeds for p in precisions]
    results: dict[str, list[dict]] = {}
    for r in range(rounds):
        for name in PEERS:
            results.setdefault(PEER_NAMES[name], []).append(measure(core, peer, name, task, steps))
            print_row(f"round {r + 1}: {PEER_NAMES[name]}", results[PEER_NAMES[name]][-1])
        for s, precision in cases:
            key = f"harness sac, {s} seed{'s' if s > 1 else ''}, {precision}"
            results.setdefault(key, []).append({"seeds": s, **measure(core, ours_fresh, task, s, steps, precision)})
            print_row(f"round {r + 1}: {key}", results[key][-1])
    base = {name: float(np.mean([x["steps_per_s"] for x in results[PEER_NAMES[name]]])) for name in PEERS}
    summary = []
    for key, rows in results.items():
        mean = {k: float(np.mean([x[k] for x in rows])) for k in rows[0]}
        summary.append({"name": key, **mean, **{f"x_{name}": mean["steps_per_s"] / base[name] for name in PEERS}})
    return summary
