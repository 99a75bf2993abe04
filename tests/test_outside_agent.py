"""An agent from outside `agents/` (docs/examples/my_sac.py, the code docs/agents.md shows) trains
through the command line, resumes from checkpoints, plays from its policy file and reports, with
nothing in the harness edited; a name that does not resolve is one line and exit code 2."""

import sys

import pandas as pd
import pytest
from rerun.chunk import RrdReader

from conftest import ROOT, cli_main
from harness import registry, store, suite
from harness.errors import UserError
from harness.loop import GroupSpec, train_group

EXAMPLES = ROOT / "docs" / "examples"
NAME = "my_sac:ScaledEntropySAC"
RUN_NAME = "my_sac.ScaledEntropySAC"  # its results folder's name
STARTER = "ensemble_sac:EnsembleSAC"  # the starter to copy, docs/examples/ensemble_sac.py
TASK = "cartpole-swingup"
TINY = {"steps": 400, "eval_every": 200, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100,
        "hidden": 32, "batch_size": 32, "value_episodes": 1, "precision": "fp32"}


def sets(settings: dict) -> list[str]:
    return [arg for key, value in settings.items() if key != "steps" for arg in ("--set", f"{key}={value}")]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """One seed of the outside agent trained by `harness run`, started in the folder of its module."""
    out = tmp_path_factory.mktemp("results")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(EXAMPLES)
        code = cli_main(mp, "run", "--suite", "smoke", "--agents", NAME, "--tasks", TASK, "--seeds", "1",
                        "--steps", str(TINY["steps"]), *sets(TINY), "--workers", "1", "--out", str(out))
    assert code == 0
    return out / "smoke"


@pytest.fixture(autouse=True)
def examples_importable(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))


def test_the_doc_shows_the_example_that_is_tested():
    assert f"```python\n{(EXAMPLES / 'my_sac.py').read_text()}```" in (ROOT / "docs" / "agents.md").read_text()


def test_the_doc_shows_the_starter_that_is_tested():
    assert f"```python\n{(EXAMPLES / 'ensemble_sac.py').read_text()}```" in (ROOT / "docs" / "agents.md").read_text()


def test_the_starter_trains_through_the_command_line_with_its_own_critic(tmp_path, monkeypatch):
    from harness import policy

    monkeypatch.chdir(EXAMPLES)
    small = {**TINY, "eval_every": 100, "hidden": 16, "n_q": 3, "m_q": 2, "record": "false"}
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", STARTER, "--tasks", TASK, "--seeds", "2",
                    "--steps", "300", *sets(small), "--workers", "1", "--out", str(tmp_path)) == 0
    for seed in (0, 1):
        run = store.run_dir(tmp_path, "smoke", "ensemble_sac.EnsembleSAC", TASK, seed)
        evals = pd.read_parquet(run / "evals.parquet")
        assert sorted(evals["step"].unique()) == [0, 100, 200, 300] and evals["q_initial"].notna().all()
        assert store.read_json(run / "status.json")["state"] == "done"
    agent, step = policy.load(run, code={STARTER: registry.lookup(STARTER)})
    assert step == 300 and agent.critic.n_q == agent.critic_target.n_q == 3  # its make_critic's, not SAC's twins


def test_it_trains_through_the_command_line_into_the_usual_layout(results):
    run = results / "runs" / f"agent={RUN_NAME}" / f"task={TASK}" / "seed=0"
    assert sorted(pd.read_parquet(run / "evals.parquet")["step"].unique()) == [0, 200, 400]
    train = pd.read_parquet(run / "train.parquet")
    assert list(train["step"]) == [100, 200, 300, 400] and train["alpha"].notna().sum() == 3
    assert len(pd.read_parquet(run / "values.parquet")) == 3  # a soft critic: one value episode per evaluation
    meta = store.read_config(run)
    assert (meta["agent"], meta["base_agent"], meta["config"]["entropy_scale"]) == (RUN_NAME, NAME, 0.5)
    assert store.read_json(run / "status.json")["state"] == "done"
    assert (run / "policy" / "step_400.pt").exists()
    entities = {c.entity_path for c in RrdReader(run / "rollouts" / "step_400.rrd").stream().to_chunks()}
    assert {f"/{RUN_NAME}/q", f"/{RUN_NAME}/log_prob", f"/{RUN_NAME}/q_gap"} <= entities


@pytest.mark.slow
def test_an_interrupted_run_resumes_to_the_same_numbers(results, tmp_path):
    s = suite.load("smoke")
    agent = s.adopt(NAME)
    spec = GroupSpec("smoke", agent, TASK, [0], s.config(agent, TASK, TINY), tmp_path, base=s.base(agent))
    assert not train_group(spec, lambda p: None, should_stop=lambda: True)  # checkpointed after one episode
    assert store.read_json(spec.run_dir(0) / "status.json")["step"] == 100
    assert train_group(spec, lambda p: None)
    resumed, uninterrupted = (pd.read_parquet(r / "evals.parquet").drop(columns="wall_time_s")
                              for r in (spec.run_dir(0), store.run_dir(results.parent, "smoke", agent, TASK, 0)))
    pd.testing.assert_frame_equal(resumed, uninterrupted)


@pytest.mark.slow
def test_at_entropy_scale_one_it_is_sac_number_for_number(tmp_path):
    s = suite.load("smoke")
    agent = s.adopt(NAME)
    evals = []
    for name, base, settings in (("sac", "", {}), (agent, NAME, {"entropy_scale": 1.0})):
        cfg = s.config(name, TASK, {**TINY, "record": False, **settings})
        spec = GroupSpec("smoke", name, TASK, [0], cfg, tmp_path, base=base)
        train_group(spec, lambda p: None)
        evals.append(pd.read_parquet(spec.run_dir(0) / "evals.parquet").drop(columns=["agent", "wall_time_s"]))
    pd.testing.assert_frame_equal(*evals)


def test_it_records_from_its_policy_file_and_reports(results, monkeypatch, tmp_path):
    out = tmp_path / "played.rrd"
    assert cli_main(monkeypatch, "record", str(results), "--agent", RUN_NAME, "--task", TASK, "--out", str(out),
                    "--agent-code", NAME) == 0
    entities = {c.entity_path for c in RrdReader(out).stream().to_chunks()}
    assert f"/{RUN_NAME}/q_gap" in entities
    assert cli_main(monkeypatch, "report", str(results), "--out", str(tmp_path / "report"), "--reps", "20") == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert RUN_NAME in report and (tmp_path / "report" / "figures" / "temperature_entropy.png").exists()


def test_the_report_takes_it_as_the_baseline_of_every_other_agent(results, tiny_run, monkeypatch, tmp_path):
    out = tmp_path / "report"
    assert cli_main(monkeypatch, "report", str(results), str(tiny_run[0] / "smoke"), "--baseline", RUN_NAME,
                    "--out", str(out), "--reps", "20") == 0
    for table in ("probability_of_improvement", "pairs"):
        compared = pd.read_csv(out / "tables" / f"{table}.csv")
        assert set(zip(compared["agent"], compared["other"])) == {(RUN_NAME, "sac"), (RUN_NAME, "td3")}


def test_a_suite_file_names_it_and_builds_variants_of_it(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(f'agents = ["sac", "{NAME}"]\ntasks = ["{TASK}"]\n'
                    f'[variant.half]\nbase = "{NAME}"\nentropy_scale = 0.25\n'
                    f'[sweep.scale]\nbase = "{NAME}"\nentropy_scale = [1.0, 2.0]\n')
    s = suite.load(str(path))
    assert s.agents == ["sac", RUN_NAME, "half", f"{RUN_NAME}.entropy_scale-1", f"{RUN_NAME}.entropy_scale-2"]
    assert [s.config(a, TASK)["entropy_scale"] for a in s.agents[1:]] == [0.5, 0.25, 1.0, 2.0]
    assert {s.base(a) for a in s.agents[1:]} == {NAME}


def test_a_package_registers_it_through_an_entry_point(tmp_path, monkeypatch, capsys):
    dist = tmp_path / "my_sac_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-sac-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{registry.ENTRY_POINTS}]\nscaled-sac = {NAME}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert registry.lookup("scaled-sac").cls is registry.lookup(NAME).cls
    assert cli_main(monkeypatch, "list") == 0
    assert "scaled-sac" in capsys.readouterr().out


@pytest.mark.parametrize("name, message", [
    ("nomodule:Agent", "cannot import nomodule: No module named 'nomodule'"),
    ("my_sac:Nope", "module my_sac has no 'Nope'"),
    ("my_sac:Param", "lacks act, q_value, update"),  # a class, but not an agent
    ("agents.sac:squashed_log_prob", "is a function, not a class"),
    ("agents.sac:SAC", "is the class of the built-in agents sac, sac-fixed: name one of them"),
    (":SAC", "name an outside agent as module:Class"),
])
def test_a_name_that_does_not_resolve_is_one_line_and_exit_2(name, message, tmp_path, monkeypatch, capsys):
    code = cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", name, "--out", str(tmp_path))
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("harness: error:") and err.count("\n") == 1, err
    assert message in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_a_subclass_that_declares_no_hyperparameters_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    """sac.SAC keeps its PARAMS in its module, as `agents` registers it: a subclass restates them."""
    (tmp_path / "bare_sac.py").write_text('from agents import sac\n\n\nclass Bare(sac.SAC):\n    """SAC"""\n')
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", "bare_sac:Bare", "--out", str(tmp_path / "r")) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: agent 'bare_sac:Bare' declares no hyperparameters: give it PARAMS"), err
    assert err.count("\n") == 1 and not (tmp_path / "r").exists()


# An outside agent with a constraint between two of its keys, as a REDQ-style ensemble has.
ENSEMBLE = '''from agents import sac
from agents.params import Param


class Ensemble(sac.SAC):
    """SAC with the sizes of a critic ensemble"""

    PARAMS = {**sac.PARAMS, "n_q": Param(4, 1, 100), "m_q": Param(2, 1, 100)}

    @classmethod
    def check_params(cls, cfg):
        if cfg["m_q"] > cfg["n_q"]:
            return f"m_q ({cfg['m_q']}) is the size of a subset of the n_q ({cfg['n_q']}) critics"
        return super().check_params(cfg)
'''


@pytest.mark.parametrize("settings, said", [
    (["--set", "m_q=5"], "agent 'ensemble:Ensemble': m_q (5) is the size of a subset of the n_q (4) critics"),
    (["--set", "log_std_min=3"], "agent 'ensemble:Ensemble': log_std_min (3) must be below log_std_max (2)"),
])
def test_an_agent_refuses_its_own_bad_combination_at_dry_run(tmp_path, monkeypatch, capsys, settings, said):
    (tmp_path / "ensemble.py").write_text(ENSEMBLE)
    monkeypatch.chdir(tmp_path)
    run = ["run", "--suite", "smoke", "--agents", "ensemble:Ensemble", "--tasks", TASK, "--out", str(tmp_path / "out")]
    assert cli_main(monkeypatch, *run, "--set", "m_q=4", "--dry-run") == 0
    capsys.readouterr()
    assert cli_main(monkeypatch, *run, *settings, "--dry-run") == 2
    err = capsys.readouterr().err
    assert err == f"harness: error: {said}\n"
    assert not (tmp_path / "out").exists()


ODD = '''from agents import sac


class Odd(sac.SAC):
    """SAC whose check of its settings misbehaves"""

    PARAMS = sac.PARAMS

    @classmethod
    def check_params(cls, cfg):
        {check}
'''


@pytest.mark.parametrize("check, said", [
    ("return cfg['no_such_key']", "agent 'odd:Odd': its check_params raised KeyError: 'no_such_key'"),
    ("return False", "agent 'odd:Odd': check_params must return None or what is wrong, got False"),
    ("return 'n_q must be\\nat least 2'", "agent 'odd:Odd': n_q must be at least 2"),
])
def test_an_agents_check_that_misbehaves_is_one_line(tmp_path, monkeypatch, check, said):
    (tmp_path / "odd.py").write_text(ODD.format(check=check))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "odd", raising=False)  # each case's module, not the one imported before
    s = suite.load("smoke")
    with pytest.raises(UserError) as e:
        s.config(s.adopt("odd:Odd"), TASK)
    assert str(e.value) == said


def test_an_agents_check_sees_a_copy_of_the_configuration(tmp_path, monkeypatch):
    (tmp_path / "odd.py").write_text(ODD.format(check="cfg['gamma'] = 0.5"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "odd", raising=False)
    s = suite.load("smoke")
    assert s.config(s.adopt("odd:Odd"), TASK)["gamma"] == 0.99


def test_an_agent_without_a_check_is_complete():
    from agents import ddpg
    from agents.protocol import missing

    assert not hasattr(ddpg.DDPG, "check_params") and missing(ddpg.DDPG) == []


def test_a_module_of_the_working_directory_that_a_standard_one_shadows_says_which_was_imported(tmp_path, monkeypatch,
                                                                                              capsys):
    (tmp_path / "json.py").write_text(ENSEMBLE.replace("Ensemble", "X"))
    monkeypatch.chdir(tmp_path)
    assert cli_main(monkeypatch, "run", "--suite", "smoke", "--agents", "json:X", "--out", str(tmp_path / "out"),
                    "--dry-run") == 2
    err = capsys.readouterr().err
    assert err.startswith(f"harness: error: agent 'json:X': module json has no 'X'; the json imported is the standard "
                          f"library's, {sys.modules['json'].__file__}, not {tmp_path / 'json.py'} of the working "
                          "directory") and err.count("\n") == 1
