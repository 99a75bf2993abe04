"""Hyperparameters documented where they are defined: the docs table, `harness list` and `--set`'s
errors read each key's meaning from its Param, and the configuration hash never sees it."""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from agents import AGENTS
from conftest import cli_main
from harness import config, paramdocs
from harness.errors import UserError

ROOT = Path(__file__).resolve().parent.parent


def test_every_built_in_key_says_what_it_means():
    for agent in AGENTS:
        undocumented = [key for key, p in config.params(agent).items() if not p.doc]
        assert not undocumented, f"{agent}: {undocumented}"
        unsourced = [key for key, p in AGENTS[agent].params.items() if not p.source]
        assert not unsourced, f"{agent}: {unsourced}"


def test_the_committed_docs_table_is_what_the_params_render():
    text = paramdocs.PROTOCOL.read_text()
    assert paramdocs.splice(text) == text, "run `python -m harness.paramdocs` to regenerate docs/protocol.md's table"
    assert text.count(paramdocs.BEGIN) == text.count(paramdocs.END) == 1


def test_the_table_has_a_row_per_default_and_names_who_has_it():
    table = paramdocs.table()
    assert "| `gamma` | 0.99 | [0, 1) | all | discount factor per chosen action" in table
    assert "| `alpha` | 0.1 | (0, 10000] | `sac` |" in table and "| `alpha` | 0.2 | (0, 10000] | `sac-fixed` |" in table
    assert "| `policy_delay` | 2 | [1, 1,000] | `td3` |" in table
    assert "| `record` | true | true or false | all |" in table
    keys = {line.split("`")[1] for line in table.splitlines()[2:]}
    assert keys == {key for agent in AGENTS for key in config.defaults(agent)}


def test_the_hash_sees_values_only(monkeypatch):
    """The resolved configuration is the defaults as plain JSON values, so a doc or source cannot
    reach `config_hash`: with every doc and source rewritten, each agent's default hash is the same."""
    before = {}
    for agent in AGENTS:
        cfg = config.resolve(agent, [])
        assert cfg == json.loads(json.dumps(cfg)) == {k: p.default for k, p in config.params(agent).items()}
        before[agent] = config.config_hash(cfg)

    def rewritten(params: dict) -> dict:
        return {k: replace(p, doc="something else", source="elsewhere") for k, p in params.items()}

    monkeypatch.setattr(config, "LOOP_PARAMS", rewritten(config.LOOP_PARAMS))
    for agent, spec in AGENTS.items():
        monkeypatch.setitem(AGENTS, agent, replace(spec, params=rewritten(spec.params)))
    assert {agent: config.config_hash(config.resolve(agent, [])) for agent in AGENTS} == before


def test_a_refused_value_names_what_the_key_means():
    with pytest.raises(UserError) as e:
        config.resolve("sac", [("--set", {"lr": 2})])
    assert str(e.value) == "--set: lr must be in (0, 1], got 2.0 (learning rate of every Adam optimizer: " \
                           "networks and temperature)"
    with pytest.raises(UserError, match=r"^--set: record must be bool, got 3 \(keep Rerun"):
        config.resolve("sac", [("--set", {"record": 3})])


def test_list_shows_each_agents_defaults(monkeypatch, capsys):
    assert cli_main(monkeypatch, "list") == 0
    out = capsys.readouterr().out
    assert "alpha=0.2 learn_alpha=false" in out and "policy_delay=2" in out and "harness list --params AGENT" in out


def test_list_params_shows_one_agents_keys(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "200")
    assert cli_main(monkeypatch, "list", "--params", "td3") == 0
    lines = capsys.readouterr().out.splitlines()
    row = next(line for line in lines if " policy_delay " in line)
    assert "[1, 1,000]" in row and "critic updates per actor and target update" in row and "Fujimoto" in row
    assert not any(" alpha " in line for line in lines)


def test_list_params_of_an_unknown_agent_is_one_line_and_exit_2(monkeypatch, capsys):
    assert cli_main(monkeypatch, "list", "--params", "tdd") == 2
    assert capsys.readouterr().err.count("\n") == 1
