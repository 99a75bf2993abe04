"""What the training loop writes of an agent from what the agent declares, never from its name:
train.parquet's metric columns from its `train_metrics`, config.json's evaluation action from its
`eval_action`."""

import sys

import pandas as pd
import pytest

from agents import AGENTS
from conftest import cli_main
from harness import store, suite
from harness.loop import GroupSpec, RunGroup, train_group
from harness.report.protocol import run_protocol

TASK = "cartpole-swingup"
TINY = {"steps": 400, "eval_every": 200, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100,
        "batch_size": 16, "hidden": 16, "record": False, "value_episodes": 0, "precision": "fp32"}

TWICE_Q = '''from agents import sac


class TwiceQ(sac.SAC):
    """SAC that also logs twice its Q"""

    PARAMS = sac.PARAMS
    train_metrics = ("critic_loss", "actor_loss", "alpha", "entropy", "q", "twice_q")

    def update(self, batch):
        metrics = super().update(batch)
        return {**metrics, "twice_q": 2 * metrics["q"]}
'''


def outside_spec(tmp_path, monkeypatch, module: str, source: str, cls: str) -> GroupSpec:
    """A one-seed group of the outside agent `module:cls`, its module written from `source` into tmp_path."""
    (tmp_path / f"{module}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    s = suite.load("smoke")
    agent = s.adopt(f"{module}:{cls}")
    return GroupSpec("smoke", agent, TASK, [0], s.config(agent, TASK, TINY), tmp_path / "results", base=s.base(agent))


def test_train_parquet_keeps_every_metric_the_agent_declares(tmp_path, monkeypatch):
    spec = outside_spec(tmp_path, monkeypatch, "twice_q", TWICE_Q, "TwiceQ")
    assert train_group(spec, lambda p: None)
    path = spec.run_dir(0) / "train.parquet"
    learned = pd.read_parquet(path).dropna(subset=["q"])
    assert len(learned) == 3 and (learned["twice_q"] == 2 * learned["q"]).all()
    assert list(store.read_rows(path, store.TRAIN_SCHEMA).columns) == store.TRAIN_SCHEMA.names  # as reports read it


OWN_METRICS = '''from agents import sac


class Spread(sac.SAC):
    """SAC that also logs scalars of its own, undeclared"""

    PARAMS = sac.PARAMS

    def update(self, batch):
        metrics = super().update(batch)
        return {**metrics, "half_q": metrics["q"] / 2, "return": metrics["q"]}
'''


def test_an_agents_own_metrics_land_in_columns_named_after_it_and_survive_a_resume(tmp_path, monkeypatch):
    spec = outside_spec(tmp_path, monkeypatch, "own_metrics", OWN_METRICS, "Spread")
    assert not train_group(spec, lambda p: None, should_stop=lambda: True)  # stopped after its first episode
    assert train_group(spec, lambda p: None)
    train = pd.read_parquet(spec.run_dir(0) / "train.parquet")
    half, own_return = f"{spec.agent}/half_q", f"{spec.agent}/return"
    assert list(train.columns)[-4:] == [half, own_return, "steps_per_s", "wall_time_s"]
    learned = train.dropna(subset=["q"])
    assert len(learned) == 3 and (learned[half] == learned["q"] / 2).all()
    assert (learned[own_return] == learned["q"]).all()
    assert (train["return"] != train[own_return]).all()  # the episode's return is the harness's, not the agent's
    read = store.load(tmp_path / "results" / "smoke", "train")  # as reports read it
    pd.testing.assert_series_equal(read[half], train[half])


@pytest.mark.parametrize("name", AGENTS)
def test_every_built_in_agent_writes_the_train_schema_that_reads_every_run(name):
    # One schema reads every run's training rows, the committed ones among them; an agent that logs
    # fewer metrics (td3, ddpg: no alpha, no entropy) leaves those columns empty.
    assert store.train_schema(AGENTS[name].cls.train_metrics) == store.TRAIN_SCHEMA


@pytest.mark.parametrize("metrics, said", [
    ('("q", "return")', "train_metrics names return, which train.parquet keeps of every episode itself"),
    ('["q"]', "lacks train_metrics (a tuple of metric names) of the agent interface"),
    ("None", "lacks train_metrics (a tuple of metric names) of the agent interface"),
])
def test_train_metrics_that_cannot_be_columns_of_their_own_are_one_line(tmp_path, monkeypatch, capsys, metrics, said):
    (tmp_path / "odd_metrics.py").write_text(f"from agents import sac\n\n\nclass Odd(sac.SAC):\n"
                                             f"    PARAMS = sac.PARAMS\n    train_metrics = {metrics}\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "odd_metrics", raising=False)  # a module of each case's own
    assert cli_main(monkeypatch, "list", "--params", "odd_metrics:Odd") == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: agent 'odd_metrics:Odd'") and err.count("\n") == 1, err
    assert said in err, err


@pytest.mark.parametrize("name, words", [("sac", "tanh of the mean"), ("sac-fixed", "tanh of the mean"),
                                         ("td3", "the actor's output, without exploration noise"),
                                         ("ddpg", "the actor's output, without exploration noise")])
def test_config_json_says_the_deterministic_action_in_the_agents_own_words(tmp_path, name, words):
    spec = GroupSpec("smoke", name, TASK, [0], suite.load("smoke").config(name, TASK, TINY), tmp_path)
    RunGroup(spec, lambda p: None).files.write_configs(0)
    meta = store.read_config(spec.run_dir(0))
    assert meta["protocol"]["eval_action"] == words and meta["protocol"]["eval_policy"] == "deterministic"
    assert run_protocol(meta)["policy"] == "deterministic"


def test_an_agent_that_does_not_say_its_deterministic_action_is_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "unsaid.py").write_text("from agents import sac\n\n\nclass Unsaid(sac.SAC):\n"
                                        "    PARAMS = sac.PARAMS\n    eval_action = None\n")
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "list", "--params", "unsaid:Unsaid") == 2
    err = capsys.readouterr().err
    assert err == ("harness: error: agent 'unsaid:Unsaid' lacks eval_action (its deterministic action in words) "
                   "of the agent interface; see docs/agents.md\n"), err


def test_every_event_says_the_rate_the_loop_last_measured(tmp_path, monkeypatch):
    from harness import loop

    clock = [0.0]

    def perf_counter() -> float:  # 0.1 s a call: the loop measures its rate every few steps
        clock[0] += 0.1
        return clock[0]

    monkeypatch.setattr(loop.time, "perf_counter", perf_counter)
    sent = []
    spec = GroupSpec("smoke", "sac", TASK, [0], suite.load("smoke").config("sac", TASK, TINY), tmp_path)
    assert train_group(spec, sent.append)
    events = [p for p in sent if p.event]
    assert [p.event.split(":")[0] for p in events] == ["eval at 0", "eval at 200", "eval at 400", "done"]
    assert events[0].steps_per_s is None  # nothing measured before the first evaluation
    measured = [p.steps_per_s for p in sent if not p.event]
    assert measured and all(rate > 0 for rate in measured)
    for event in events[1:]:
        before = [p.steps_per_s for p in sent[:sent.index(event)] if not p.event]
        assert event.steps_per_s == before[-1]
