"""What a figure calls each agent. A variant's or an arm's name spells every setting that made it
(`sac.precision-bf16.seeding-seedsequence-1.value_episodes-2`); a figure says the base agent and
only the settings that differ between it and the other agents of that base in the report,
`sac (precision=bf16, seeding=seedsequence-1, value_episodes=2)`. Tables keep the full name, so
that nothing is lost."""

import json

import pandas as pd


def setting_text(value: object) -> str:
    """A setting as a label shows it: as a folder name does, and `unset` where a run's configuration
    lacks the key (an arm made before the key existed)."""
    from harness.suite import value_name

    return "unset" if value is None else value_name(value)


def labels(runs: pd.DataFrame) -> dict[str, str]:
    """A label per agent of `runs` (merged runs: `agent`, `base_agent`, `overrides`). An agent that is
    its own base keeps its name; a variant shows the keys whose settings differ among its base's
    variants here, or all of its settings where it is the only one."""
    first = runs.drop_duplicates("agent")
    base = dict(zip(first["agent"], first["base_agent"]))
    settings = {a: json.loads(o) for a, o in zip(first["agent"], first["overrides"])}
    out = {}
    for agent, of in base.items():
        if agent == of or not settings[agent]:
            out[agent] = agent
            continue
        siblings = [a for a, b in base.items() if b == of and a != b]
        keys = sorted(k for k in set().union(*(settings[a] for a in siblings))
                      if len({json.dumps(settings[a].get(k), sort_keys=True) for a in siblings}) > 1)
        shown = keys or sorted(settings[agent])
        out[agent] = f"{of} ({', '.join(f'{k}={setting_text(settings[agent].get(k))}' for k in shown)})"
    return out
