"""Hyperparameters: the loop's defaults, each agent's, and how a suite's settings override them.

A run's resolved configuration is a flat dict; its hash decides whether stored results belong
to the same experiment.
"""

import hashlib
import json
import tomllib

from agents import AgentSpec
from agents.params import SAC_TABLE_1, Param
from harness import registry, seeding
from harness.errors import UserError, unknown

MAX_STEPS = 100_000_000  # a billion-step run is a typo here, not an experiment

LOOP_PARAMS = {
    "steps": Param(1_000_000, 1, MAX_STEPS, doc="environment control steps per run"),
    "eval_every": Param(10_000, 1, MAX_STEPS, doc="environment steps between evaluations"),
    "eval_episodes": Param(10, 1, 1000, doc="episodes per evaluation, deterministic action"),
    "episode_steps": Param(1000, 1, 1_000_000, doc="steps per episode, a truncation", source="DMC's time limit"),
    "action_repeat": Param(1, 1, 1000, doc="environment steps each chosen action is held for"),
    "init_steps": Param(10_000, 0, MAX_STEPS, doc="uniform-random actions, without updates, before learning",
                        source="harness choice, shared by all agents (pytorch_sac: 5,000; TD3 repo: 25,000)"),
    "batch_size": Param(256, 1, 65_536, doc="transitions per minibatch", source=SAC_TABLE_1),
    "replay_size": Param(1_000_000, 1, 10_000_000, doc="transitions the replay buffer holds", source=SAC_TABLE_1),
    "updates_per_step": Param(1, 1, 1000, source=SAC_TABLE_1,
                              doc="gradient updates per chosen action (held for action_repeat environment steps)"),
    # `auto` never reaches a run's configuration: planning makes it fp32 or bf16 (harness/precision.py).
    "precision": Param("auto", choices=("auto", "fp32", "bf16"),
                       doc="arithmetic of updates and actions: fp32, bf16 autocast, or auto: bf16 where the "
                           "training device has native bf16 matrix units (AMX, CUDA capability 8.0+), else fp32"),
    "checkpoint_every": Param(0, 0, MAX_STEPS, doc="environment steps between checkpoints; 0: at each evaluation"),
    # A soft critic (SAC's) is evaluated by playing its stochastic policy and measuring by Monte
    # Carlo the soft return its Q estimates; agents with a plain critic need none.
    "value_episodes": Param(2, 0, 1000,
                            doc="stochastic-policy episodes per evaluation that measure a soft critic's value"),
    "record": Param(True, doc="keep Rerun recordings of a scored evaluation episode"),
    "record_every": Param(0, 0, MAX_STEPS, doc="also record at every k-th evaluation; 0: at the final one only"),
    # A key of the config, so results made under an earlier scheme differ in their hash and are
    # never mixed with these.
    "seeding": Param(seeding.SCHEME, choices=(seeding.SCHEME,),
                     doc="how every random stream derives from the seed (harness/seeding.py)"),
}


def params(agent: str, spec: AgentSpec | None = None) -> dict[str, Param]:
    """Every key of an agent's runs, with its default and bounds. `spec`: the agent's, where the
    caller has it (a run's agent, which the name in its folder must not choose)."""
    own = (spec or registry.lookup(agent)).params
    clash = sorted(set(own) & set(LOOP_PARAMS))
    if clash:
        raise UserError(f"agent {agent!r}: its PARAMS redefine the loop's {', '.join(clash)}")
    return {**LOOP_PARAMS, **own}


def defaults(agent: str) -> dict:
    return {key: p.default for key, p in params(agent).items()}


def parse_value(text: str) -> object:
    """A `--set` value as TOML reads it (1e-4, 3, true, "x"); a bare word stays a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def coerce(key: str, value: object, param: Param, where: str) -> object:
    """Check `value` against the type of the key's default and its bounds; ints are accepted for floats.
    The error names what the key means, so a mistyped key's purpose needs no look-up."""
    default = param.default
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, str)
    meaning = f" ({param.doc})" if param.doc else ""
    if not ok:
        raise UserError(f"{where}: {key} must be {type(default).__name__}, got {value!r}{meaning}")
    if not param.accepts(value):
        raise UserError(f"{where}: {key} must be {param.valid()}, got {value!r}{meaning}")
    return value


def resolve(agent: str, layers: list[tuple[str, dict]], spec: AgentSpec | None = None) -> dict:
    """Apply override layers (lowest precedence first) to the agent's defaults, checking each key
    and then, with the agent's `check_params`, the whole; `spec` as for `params`."""
    spec = spec or registry.lookup(agent)
    keys = params(agent, spec)
    cfg = {key: p.default for key, p in keys.items()}
    for where, layer in layers:
        for key, value in layer.items():
            if key not in cfg:
                raise unknown(f"key for agent {agent} in {where}:", key, sorted(cfg))
            cfg[key] = coerce(key, value, keys[key], where)
    for key in ("episode_steps", "eval_every", "steps"):
        if cfg[key] % cfg["action_repeat"]:
            raise UserError(f"{key} ({cfg[key]}) must be a multiple of action_repeat ({cfg['action_repeat']})")
    check_params(agent, spec, cfg)
    return cfg


def check_params(agent: str, spec: AgentSpec, cfg: dict) -> None:
    """The agent's own check of a configuration as a whole (`check_params`, which it may leave out),
    as one line that names the agent: its code runs here, so whatever it raises is one line too."""
    check = getattr(spec.cls, "check_params", None)
    if check is None:
        return
    try:
        problem = check(dict(cfg))
    except Exception as e:
        raise UserError(f"agent {agent!r}: its check_params raised {registry.why(e)}") from None
    if problem is None:
        return
    if not isinstance(problem, str) or not problem.strip():
        raise UserError(f"agent {agent!r}: check_params must return None or what is wrong, got {problem!r}")
    raise UserError(f"agent {agent!r}: {' '.join(problem.split())}")


def config_hash(cfg: dict) -> str:
    """Short stable hash of a resolved configuration."""
    blob = json.dumps(cfg, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
