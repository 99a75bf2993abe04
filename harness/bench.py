"""`harness bench`: environment steps/s of our SAC against Stable-Baselines3's, in one run.

Both train SAC with the same networks (2x256), batch (256) and one update per environment
step, on one thread, on the same task; they run alternately so that a noisy machine slows both
alike. Our figure comes from the real training loop (per-episode steps/s in train.parquet),
after a random-action episode that neither side times.
"""

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from harness.config import resolve
from harness.errors import UserError
from harness.loop import GroupSpec, RunGroup

INIT = 1000  # one random-action episode before updates, untimed on both sides


def ours(task: str, seeds: int, steps: int, precision: str, root: Path) -> dict:
    """Steps/s of an S-seed group (summed over seeds), ms per update, and the share of the loop's
    time spent outside the updates (environment, replay, acting, logging)."""
    cfg = resolve("sac", [("bench", {
        "steps": INIT + steps, "init_steps": INIT, "eval_every": INIT + steps, "eval_episodes": 1,
        "replay_size": INIT + steps, "precision": precision, "record": False})])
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
    timed = [row for row in group.train[0] if row["step"] > INIT]
    per_seed = float(np.mean([row["steps_per_s"] for row in timed]))
    loop_seconds = sum(row["length"] / row["steps_per_s"] for row in timed)
    updates = steps * cfg["updates_per_step"]
    return {"steps_per_s": per_seed * seeds, "update_ms": update_seconds / updates * 1e3,
            "overhead": 1.0 - update_seconds / loop_seconds}


def sb3(task: str, steps: int) -> float:
    """Steps/s of Stable-Baselines3's SAC through shimmy's dm_control wrapper."""
    try:
        import gymnasium as gym
        from shimmy.dm_control_compatibility import DmControlCompatibilityV0
        from stable_baselines3 import SAC
    except ImportError:
        raise UserError("harness bench needs the bench extra: pip install -e '.[bench]'") from None
    from harness.env import split_task, suite

    domain, name = split_task(task)
    env = gym.wrappers.FlattenObservation(DmControlCompatibilityV0(suite.load(domain, name, task_kwargs={"random": 0})))
    model = SAC("MlpPolicy", env, learning_rate=3e-4, buffer_size=INIT + steps, learning_starts=INIT,
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1,
                policy_kwargs={"net_arch": [256, 256]}, device="cpu", seed=0)
    model.learn(INIT)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def run(task: str, steps: int, seeds: int, rounds: int, print_row) -> list[dict]:
    """Alternate SB3 and our 1-seed fp32, S-seed fp32 and S-seed bf16 groups, `rounds` times."""
    if steps < 1000 or steps % 1000:
        raise UserError(f"--steps must be a positive multiple of 1000 (whole episodes), got {steps}")
    torch.set_num_threads(1)
    ours_cases = [(1, "fp32"), (seeds, "fp32"), (seeds, "bf16")]
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for s, precision in ours_cases:
                results.setdefault("sb3", []).append({"steps_per_s": sb3(task, steps)})
                print_row(f"round {r + 1}: Stable-Baselines3 SAC, 1 seed", results["sb3"][-1])
                key = f"harness sac, {s} seed{'s' if s > 1 else ''}, {precision}"
                results.setdefault(key, []).append(ours(task, s, steps, precision, Path(tmp) / f"{r}-{s}-{precision}"))
                print_row(f"round {r + 1}: {key}", results[key][-1])
    base = float(np.mean([x["steps_per_s"] for x in results["sb3"]]))
    summary = []
    for key, rows in results.items():
        summary.append({"name": key, **{k: float(np.mean([x[k] for x in rows])) for k in rows[0]},
                        "ratio": float(np.mean([x["steps_per_s"] for x in rows])) / base})
    return summary
