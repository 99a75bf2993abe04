"""A group's recordings while it trains: the first episode of a scored evaluation, captured while it
is scored, into each seed's <run>/rollouts/step_<N>.rrd. A recording that fails is reported and
skipped: it must never cost the results."""

import time
from collections.abc import Callable

import numpy as np

from harness import store
from harness.env import Env
from harness.group import GroupSpec


def start(envs: list[Env], lanes: list[int], spec: GroupSpec, event: Callable[[str], None]) -> dict:
    """A `record.Capture` per lane of `lanes`, for the first episode of the evaluation about to run
    on `envs`."""
    from harness import record

    try:
        camera = record.camera_available(envs[0])
        stride = spec.config["episode_steps"] + 1
        return {k: record.Capture(envs[k], spec.agent, stride, camera) for k in lanes}
    except Exception as e:
        event(f"recording failed: {e}")
        return {}


def write(captures: dict, result: np.ndarray, spec: GroupSpec, step: int, event: Callable[[str], None]) -> None:
    """Each captured episode to its seed's rollouts/step_<N>.rrd, saying which scored episode it is
    (`result`: the evaluation's `[S, episodes, 3]`)."""
    from harness import record

    for k, capture in captures.items():
        seed, began = spec.seeds[k], time.perf_counter()
        path = store.rollout_path(spec.run_dir(seed), step)
        capture.rollout.about = (
            f"Episode 0 of the evaluation at step {step} of {spec.agent}/{spec.task}/seed={seed}, recorded "
            f"while it was scored: its return, {float(result[k, 0, 0])!r}, is the evals.parquet row with step "
            f"{step} and episode 0.")
        try:
            if capture.error is not None:
                raise RuntimeError(capture.error)
            record.write(path, [(capture.rollout, capture.env)], f"harness-{spec.suite}",
                         f"{spec.agent}/{spec.task}/seed={seed}/step={step}", capture.camera)
        except Exception as e:
            event(f"recording failed: {e}")
            continue
        event(f"recorded seed {seed} in {time.perf_counter() - began:.1f} s")
