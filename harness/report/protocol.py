"""Our evaluation protocol in the terms of the published rows (`reference.PROTOCOL`), as the runs'
config.json files record it, and in words."""

import pandas as pd

from harness import reference
from harness.report.markdown import md_text


def run_protocol(meta: dict) -> dict[str, str]:
    """A run's evaluation protocol from its config.json; what the file does not record is "unknown".
    The harness's evaluations are evaluations, and its steps are environment steps (`config.LOOP_PARAMS`)."""
    cfg, protocol = meta.get("config", {}), meta.get("protocol", {})
    episodes = protocol.get("eval_episodes", cfg.get("eval_episodes"))
    repeat = cfg.get("action_repeat")
    return {"measure": "evaluation", "episodes": str(episodes) if episodes else reference.UNKNOWN,
            "policy": eval_policy(protocol),
            "action_repeat": str(repeat) if repeat else reference.UNKNOWN, "step_unit": "environment"}


def eval_policy(protocol: dict) -> str:
    """The evaluation policy a config.json's protocol records in its field `eval_policy`; a file
    written before that field says it only in `eval_action`'s prose, which starts with it
    ("deterministic (tanh of the mean for SAC, ...)"); "unknown" where neither does."""
    if protocol.get("eval_policy"):
        return protocol["eval_policy"]
    return "deterministic" if str(protocol.get("eval_action", "")).startswith("deterministic") else reference.UNKNOWN


def shared_protocol(runs: pd.DataFrame) -> dict[str, str]:
    """The protocol these runs share, field by field; a field on which they differ reads e.g. "5 or 10".
    Runs not started yet have no config.json to say theirs, and no returns it would describe."""
    started = runs[runs["configured"]]
    runs = started if len(started) else runs
    return {key: " or ".join(sorted(set(runs[key]))) for key in reference.PROTOCOL}


def protocol_text(protocol: dict[str, str]) -> str:
    """A protocol in words, for the report's prose: 'evaluation over 10 episodes of the deterministic policy
    per seed, action repeat 1, environment steps'."""
    unknown = reference.UNKNOWN
    episodes = "an unrecorded number of" if protocol["episodes"] == unknown else md_text(protocol["episodes"])
    policy = "" if protocol["policy"] == unknown else f" of the {md_text(protocol['policy'])} policy"
    repeat = "action repeat not recorded" if protocol["action_repeat"] == unknown else \
        f"action repeat {md_text(protocol['action_repeat'])}"
    return f"{protocol['measure']} over {episodes} episodes{policy} per seed, {repeat}, {protocol['step_unit']} steps"
