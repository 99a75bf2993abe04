"""Hyperparameters: the loop's defaults, each agent's, and how a suite's settings override them.

A run's resolved configuration is a flat dict; its hash decides whether stored results belong
to the same experiment.
"""

import hashlib
import json
import tomllib

from agents import AGENTS
from harness import seeding
from harness.errors import UserError, unknown

LOOP_DEFAULTS = {
    "steps": 1_000_000,          # environment control steps per run
    "eval_every": 10_000,
    "eval_episodes": 10,
    "episode_steps": 1000,       # DMC's time limit, a truncation
    "action_repeat": 1,
    "init_steps": 10_000,        # uniform-random actions before updates start
    "batch_size": 256,
    "replay_size": 1_000_000,
    "updates_per_step": 1,
    "precision": "fp32",
    "checkpoint_every": 0,       # environment steps between checkpoints; 0: at each evaluation
    "record": True,              # keep Rerun recordings of rollouts (needs no GPU; frames where GL works)
    "record_every": 0,           # also record at every k-th evaluation; 0: at the final one only
    # How every random stream derives from the seed (harness/seeding.py). A key of the config,
    # so results made under an earlier scheme differ in their hash and are never mixed with these.
    "seeding": seeding.SCHEME,
}

CHOICES = {"precision": ("fp32", "bf16"), "seeding": (seeding.SCHEME,)}
POSITIVE = {"steps", "eval_every", "eval_episodes", "episode_steps", "action_repeat", "batch_size",
            "replay_size", "updates_per_step", "hidden", "depth", "policy_delay", "alpha", "lr"}
NON_NEGATIVE = {"init_steps", "record_every", "checkpoint_every"}


def defaults(agent: str) -> dict:
    if agent not in AGENTS:
        raise unknown("agent", agent, list(AGENTS))
    return {**LOOP_DEFAULTS, **AGENTS[agent][1]}


def parse_value(text: str) -> object:
    """A `--set` value as TOML reads it (1e-4, 3, true, "x"); a bare word stays a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def coerce(key: str, value: object, default: object, where: str) -> object:
    """Check `value` against the type of the key's default; ints are accepted for floats."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, str)
    if not ok:
        raise UserError(f"{where}: {key} must be {type(default).__name__}, got {value!r}")
    if key in CHOICES and value not in CHOICES[key]:
        raise UserError(f"{where}: {key} must be one of {', '.join(CHOICES[key])}, got {value!r}")
    if key in POSITIVE and value <= 0:
        raise UserError(f"{where}: {key} must be positive, got {value}")
    if key in NON_NEGATIVE and value < 0:
        raise UserError(f"{where}: {key} must be >= 0, got {value}")
    return value


def resolve(agent: str, layers: list[tuple[str, dict]]) -> dict:
    """Apply override layers (lowest precedence first) to the agent's defaults, checking each key."""
    cfg = defaults(agent)
    for where, layer in layers:
        for key, value in layer.items():
            if key not in cfg:
                raise unknown(f"key for agent {agent} in {where}:", key, sorted(cfg))
            cfg[key] = coerce(key, value, cfg[key], where)
    for key in ("episode_steps", "eval_every", "steps"):
        if cfg[key] % cfg["action_repeat"]:
            raise UserError(f"{key} ({cfg[key]}) must be a multiple of action_repeat ({cfg['action_repeat']})")
    return cfg


def config_hash(cfg: dict) -> str:
    """Short stable hash of a resolved configuration."""
    blob = json.dumps(cfg, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
