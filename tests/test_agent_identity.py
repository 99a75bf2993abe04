"""An outside agent has one name however it is named (module:Class, module.Class, the name a package
registers), and its runs record its code: results of other code are another configuration, which
`run --dry-run` names and refuses to mix."""

import json
import re
import shutil
import sys

import pandas as pd
import pytest

from conftest import cli_main
from harness import registry, store, workdir

CLASS, DOTTED, REGISTERED = "redq_sac:REDQSAC", "redq_sac.REDQSAC", "redq-sac"
TASK = "cartpole-swingup"
AGENT = '''from agents import sac


class REDQSAC(sac.SAC):
    """SAC as a package of its own registers it"""

    PARAMS = sac.PARAMS
'''
TINY = {"eval_every": 100, "eval_episodes": 1, "episode_steps": 100, "init_steps": 100, "hidden": 16,
        "batch_size": 32, "value_episodes": 1, "precision": "fp32"}


def run_args(agents: str, out) -> list[str]:
    sets = [arg for key, value in TINY.items() for arg in ("--set", f"{key}={value}")]
    return ["run", "--suite", "smoke", "--agents", agents, "--tasks", TASK, "--seeds", "1", "--steps", "200",
            *sets, "--workers", "1", "--out", str(out)]


def installed(folder, monkeypatch, package: str, version: str, registered: str) -> None:
    """An installed package's metadata in `folder`, on sys.path, that registers `registered`
    (entry point lines) in the harness's group."""
    dist = folder / f"{package.replace('-', '_')}-{version}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {package}\nVersion: {version}\n")
    (dist / "entry_points.txt").write_text(f"[{registry.ENTRY_POINTS}]\n{registered}\n")
    monkeypatch.syspath_prepend(str(folder))


def install(folder, monkeypatch) -> None:
    """The agent's module and an installed package's metadata that registers it, in `folder`: the
    working directory and on sys.path, the module imported afresh."""
    (folder / "redq_sac.py").write_text(AGENT)
    installed(folder, monkeypatch, "redq-pkg", "0.1", f"{REGISTERED} = {CLASS}")
    monkeypatch.chdir(folder)
    monkeypatch.delitem(sys.modules, "redq_sac", raising=False)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The agent named module:Class, and sac, trained 200 steps by `harness run`; tests copy it."""
    out = tmp_path_factory.mktemp("identity")
    with pytest.MonkeyPatch.context() as mp:
        install(tmp_path_factory.mktemp("redq"), mp)
        assert cli_main(mp, *run_args(f"{CLASS},sac", out)) == 0
    return out


@pytest.fixture
def package(tmp_path, monkeypatch):
    """The same package, installed for one test, which may edit its code."""
    folder = tmp_path / "redq"
    folder.mkdir()
    install(folder, monkeypatch)
    return folder


def copied(trained, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(trained, out)
    return out


def test_every_spelling_is_one_agent_in_every_command(trained, package, tmp_path, monkeypatch, capsys):
    from harness.suite import spelled

    out = copied(trained, tmp_path)
    smoke = out / "smoke"
    assert sorted(p.name for p in (smoke / "runs").iterdir()) == [f"agent={REGISTERED}", "agent=sac"]
    assert registry.canonical(CLASS) == registry.canonical(DOTTED) == REGISTERED
    capsys.readouterr()
    for name in (CLASS, DOTTED, REGISTERED):
        assert cli_main(monkeypatch, *run_args(name, out), "--dry-run") == 0
        said = capsys.readouterr().out
        assert "0 run groups to train, 1 run skipped" in said and f"skip {REGISTERED}/{TASK}/seed=0: done" in said
        assert cli_main(monkeypatch, "record", str(smoke), "--agent", name, "--task", TASK, "--agent-code", name,
                        "--out", str(tmp_path / "played.rrd")) == 0
        assert cli_main(monkeypatch, "report", str(smoke), "--agents", name, "--out", str(tmp_path / "report"),
                        "--reps", "20") == 0
        assert set(pd.read_csv(tmp_path / "report" / "tables" / "runs.csv")["agent"]) == {REGISTERED}
        assert cli_main(monkeypatch, "list", "--params", name) == 0
        assert spelled(name) == (REGISTERED, REGISTERED)  # how check-agent names and builds it
        assert registry.lookup(name).cls is registry.lookup(CLASS).cls
    assert cli_main(monkeypatch, "status", str(smoke)) == 0
    assert f"{REGISTERED} " in capsys.readouterr().out


def test_a_run_records_the_code_of_its_agent(trained):
    outside = store.read_config(store.run_dir(trained, "smoke", REGISTERED, TASK, 0))["agent_code"]
    builtin = store.read_config(store.run_dir(trained, "smoke", "sac", TASK, 0))["agent_code"]
    assert outside["class"] == CLASS and outside["package"] == {"name": "redq-pkg", "version": "0.1"}
    assert builtin["class"] == "agents.sac:SAC" and "package" not in builtin
    assert set(outside["sources"]) == {"redq_sac", *builtin["sources"]}
    assert {"agents.sac", "agents.nets", "agents.lanes"} <= set(builtin["sources"])
    assert all(len(digest) == 64 for digest in outside["sources"].values())


def test_changed_agent_code_is_another_configuration(trained, package, tmp_path, monkeypatch, capsys):
    out = copied(trained, tmp_path)
    with (package / "redq_sac.py").open("a") as f:
        f.write("\n    eval_action = 'tanh of the mean, edited'\n")
    assert cli_main(monkeypatch, *run_args(CLASS, out), "--dry-run") == 2
    err = capsys.readouterr().err
    run = store.run_dir(out, "smoke", REGISTERED, TASK, 0)
    assert err.startswith(f"harness: error: {run} holds results of a different configuration (agent code: "
                          "redq_sac changed (sha256 ") and err.count("\n") == 1
    assert "--force" in err and "Traceback" not in err
    assert cli_main(monkeypatch, *run_args(REGISTERED, out), "--dry-run", "--force") == 0
    assert "1 run group to train, 0 runs skipped" in capsys.readouterr().out  # to replace its results


def test_runs_that_recorded_no_code_load_and_are_refused_as_unknown_code(trained, package, tmp_path, monkeypatch,
                                                                        capsys):
    out = copied(trained, tmp_path)
    smoke = out / "smoke"
    path = store.run_dir(out, "smoke", "sac", TASK, 0) / "config.json"
    meta = json.loads(path.read_text())
    meta.pop("agent_code", None)
    path.write_text(json.dumps(meta))
    assert cli_main(monkeypatch, "status", str(smoke)) == 0
    assert cli_main(monkeypatch, "report", str(smoke), "--out", str(tmp_path / "report"), "--reps", "20") == 0
    assert cli_main(monkeypatch, "export", str(smoke), str(tmp_path / "export")) == 0
    capsys.readouterr()
    assert cli_main(monkeypatch, *run_args("sac", out), "--dry-run") == 2
    err = capsys.readouterr().err
    assert "holds results of a different configuration (agent code: not recorded" in err and "--force" in err


def test_every_run_of_another_configuration_is_named_in_one_line(tmp_path):
    from harness.planning import refusal

    def runs(changes: list[str]) -> list[tuple]:
        return [(store.run_dir(tmp_path, "smoke", "sac", TASK, s), f"sac/{TASK}/seed={s}", changed)
                for s, changed in enumerate(changes)]

    force = "; use --force to replace them or --out for a new results folder"
    said = str(refusal(runs(["lr: 0.0003 -> 0.001", "agent code: agents.sac changed"])))
    assert said == (f"2 runs under {tmp_path / 'smoke'} hold results of a different configuration: sac/{TASK}/seed=0 "
                    f"(lr: 0.0003 -> 0.001); sac/{TASK}/seed=1 (agent code: agents.sac changed){force}")
    said = str(refusal(runs(["agent code: not recorded"] * 5)))
    assert said == (f"5 runs under {tmp_path / 'smoke'} hold results of a different configuration (agent code: not "
                    f"recorded): sac/{TASK}/seed=0, sac/{TASK}/seed=1, sac/{TASK}/seed=2; and 2 more{force}")


@pytest.mark.parametrize("code, said", [
    ("x", "agent_code must be dict, got 'x'"),
    ({"sources": [["agents.sac"]]}, "agent_code.sources must be dict, got [['agents.sac']]"),
    ({"class": 1}, "agent_code.class must be str, got 1"),
])
def test_agent_code_that_the_harness_does_not_write_is_refused(code, said):
    assert store.config_problem({"config": {}, "agent_code": code}) == said


def test_the_code_hashed_holds_the_modules_a_class_imports_constants_from_and_its_package(tmp_path, monkeypatch):
    from harness import agentcode

    pkg = tmp_path / "scaled_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from scaled_pkg.impl import Scaled\n")
    (pkg / "consts.py").write_text("SCALE = 0.5\n")
    (pkg / "later.py").write_text("FACTOR = 2\n")
    (pkg / "impl.py").write_text('''from agents import sac
from scaled_pkg.consts import SCALE


class Scaled(sac.SAC):
    """SAC with a scaled target entropy"""

    PARAMS = sac.PARAMS

    def factor(self):
        from .later import FACTOR
        return SCALE * FACTOR
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in sys.modules if m.startswith("scaled_pkg")]:
        monkeypatch.delitem(sys.modules, name)
    code = agentcode.identity("scaled_pkg.impl:Scaled")
    assert {"scaled_pkg", "scaled_pkg.impl", "scaled_pkg.consts", "scaled_pkg.later"} <= set(code["sources"])
    (pkg / "consts.py").write_text("SCALE = 2.0\n")
    assert "scaled_pkg.consts changed" in agentcode.difference(code, agentcode.identity("scaled_pkg.impl:Scaled"))


def test_the_code_hashed_holds_a_helper_module_beside_the_agent_but_no_installed_librarys(tmp_path, monkeypatch):
    """A helper file next to the agent's has no version: only its source says which code ran."""
    from harness import agentcode

    (tmp_path / "cold_helper.py").write_text("SCALE = 0.5\n")
    (tmp_path / "cold_agent.py").write_text('''import numpy
import cold_helper
from agents import sac
from harness.errors import UserError


class Cold(sac.SAC):
    """SAC with a helper module of its own"""

    PARAMS = sac.PARAMS
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in sys.modules if m.startswith("cold_")]:
        monkeypatch.delitem(sys.modules, name)
    code = agentcode.identity("cold_agent:Cold")
    assert set(code["sources"]) == {"cold_agent", "cold_helper", *agentcode.identity("sac")["sources"]}
    (tmp_path / "cold_helper.py").write_text("SCALE = 2.0\n")
    assert agentcode.difference(code, agentcode.identity("cold_agent:Cold")).startswith("agent code: cold_helper changed")


def test_the_code_hashed_is_found_without_running_any_and_is_the_same_whenever_it_is_taken(tmp_path, monkeypatch):
    """Every import the source spells, of a file outside site-packages, found where an import would
    find it without importing it: a guarded import that failed here, one for type checkers only, and
    one inside a function count before it has run as after, and an installed library does not."""
    from harness import agentcode

    files = {"site-packages/warm_lib.py": "SCALE = 0.5\n",
             "warm_gpu/__init__.py": "raise RuntimeError('no CUDA device')\n",
             "warm_gpu/kernels.py": "FUSED = 1\n",
             "warm_types.py": "raise RuntimeError('imported for type checkers only')\n",
             "warm_lazy.py": "SCALE = 0.5\n",
             "warm_cache.py": "_lazy = None\n\n\ndef lazy():\n    global _lazy\n    import warm_lazy\n    _lazy = warm_lazy\n",
             "warm_dyn.py": "SCALE = 0.5\n",
             "warm_import.py": "import importlib\n\n_dyn = None\n\n\ndef dyn():\n    global _dyn\n"
                               "    _dyn = importlib.import_module('warm_' + 'dyn')\n\n\n"
                               "def literal():\n    return __import__('warm_literal')\n",
             "warm_literal.py": "SCALE = 0.5\n",
             "warm_getattr.py": "CALLED = []\n\n\ndef __getattr__(name):\n    CALLED.append(name)\n"
                                "    raise AttributeError(name)\n",
             "src/warm_linked/__init__.py": "SCALE = 0.5\n",  # installed as a link to its source
             "cwd/warm_student.py": "SCALE = 0.5\n",  # the working directory's, found named or not
             "warm_settings.py": "import sys\n\n\nclass Settings:\n    def __getattr__(self, name):\n"
                                 "        raise KeyError(name)\n\n\nsys.modules[__name__] = Settings()\n",
             "warm_pkg/__init__.py": "from . import patch\n",  # runs before its agent, and may patch it
             "warm_pkg/patch.py": "SCALE = 0.5\n",
             "warm_pkg/gpu/__init__.py": "raise RuntimeError('no CUDA device')\n",
             "warm_pkg/gpu/kernels.py": "FUSED = 1\n",
             "tabnanny.py": "SCALE = 0.5\n",  # named like a module of Python's own
             "warm_pkg/agent.py": AGENT.replace("REDQSAC", "Warm") + '''
from typing import TYPE_CHECKING

import tabnanny
import warm_cache
import warm_getattr
import warm_import
import warm_lib
import warm_linked
import warm_settings

try:
    from warm_gpu.kernels import FUSED
except Exception:
    FUSED = None
try:
    from warm_pkg.gpu.kernels import FUSED
except Exception:
    FUSED = None
if TYPE_CHECKING:
    import warm_student
    import warm_types


def later():
    from warm_getattr import later_name
'''}
    for path, source in files.items():
        (tmp_path / path).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / path).write_text(source)
    (tmp_path / "site-packages" / "warm_linked").symlink_to(tmp_path / "src" / "warm_linked")
    monkeypatch.syspath_prepend(str(tmp_path / "site-packages"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))
    workdir.search(str(tmp_path / "cwd"))
    for name in [m for m in sys.modules if m.startswith("warm_") or m == "tabnanny"]:
        monkeypatch.delitem(sys.modules, name)
    try:  # an object in place of its module (warm_settings) reads as no file, and raises nothing
        sources = set(agentcode.identity("warm_pkg.agent:Warm")["sources"])
        assert sources - set(agentcode.identity("sac")["sources"]) == {
            "warm_pkg", "warm_pkg.agent", "warm_pkg.patch", "warm_pkg.gpu", "warm_pkg.gpu.kernels", "warm_gpu",
            "warm_gpu.kernels", "warm_types", "warm_cache", "warm_lazy", "warm_import", "warm_literal", "warm_getattr",
            "warm_linked", "warm_student", "tabnanny"}
        assert not {"warm_types", "warm_gpu", "warm_lazy", "warm_pkg.gpu", "warm_literal"} & set(sys.modules)  # nothing ran
        assert sys.modules["warm_getattr"].CALLED == []
        sys.modules["warm_cache"].lazy()
        sys.modules["warm_import"].dyn()  # an import the source does not spell, kept in a global
        assert set(agentcode.identity("warm_pkg.agent:Warm")["sources"]) == sources
    finally:
        for name in [m for m in sys.modules if m.startswith("warm_") or m == "tabnanny"]:
            del sys.modules[name]


# A package that re-exports its agent, as a package's __init__ often does: `reexp_pkg:Scaled` and
# `reexp_pkg.impl:Scaled` spell one class.
REEXPORTED = {"reexp_pkg/__init__.py": "from reexp_pkg.impl import Scaled\n",
              "reexp_pkg/impl.py": AGENT.replace("REDQSAC", "Scaled"),
              "other_agent.py": AGENT.replace("REDQSAC", "Other")}
OWN = "reexp_pkg.impl.Scaled"  # its name: the module that defines it


def reexporting(folder, monkeypatch, registered: str = "") -> None:
    """REEXPORTED in `folder`, the working directory, imported afresh; with an installed package's
    metadata that registers `registered` (entry point lines) where given, the folder on sys.path."""
    for path, source in REEXPORTED.items():
        (folder / path).parent.mkdir(exist_ok=True)
        (folder / path).write_text(source)
    if registered:
        installed(folder, monkeypatch, "reexp-pkg", "0.2", registered)
    monkeypatch.chdir(folder)
    for name in [m for m in sys.modules if m.startswith(("reexp_pkg", "other_agent"))]:
        monkeypatch.delitem(sys.modules, name)


def test_a_class_its_package_re_exports_is_one_agent_under_either_module(tmp_path, monkeypatch, capsys):
    reexporting(tmp_path, monkeypatch)
    out = tmp_path / "results"
    assert cli_main(monkeypatch, *run_args("reexp_pkg:Scaled", out)) == 0
    capsys.readouterr()
    assert cli_main(monkeypatch, *run_args("reexp_pkg.impl:Scaled", out)) == 0
    assert "0 run groups to train, 1 run skipped" in capsys.readouterr().out
    smoke = out / "smoke"
    assert [p.name for p in (smoke / "runs").iterdir()] == [f"agent={OWN}"]
    assert store.read_config(store.run_dir(out, "smoke", OWN, TASK, 0))["base_agent"] == "reexp_pkg.impl:Scaled"
    assert cli_main(monkeypatch, "report", str(smoke), "--out", str(tmp_path / "report"), "--reps", "20") == 0
    assert set(pd.read_csv(tmp_path / "report" / "tables" / "runs.csv")["agent"]) == {OWN}
    for spelling in ("reexp_pkg:Scaled", "reexp_pkg.Scaled", "reexp_pkg.impl:Scaled", OWN):  # report takes each
        assert cli_main(monkeypatch, "report", str(smoke), "--agents", spelling, "--out", str(tmp_path / spelling),
                        "--reps", "20") == 0
        assert set(pd.read_csv(tmp_path / spelling / "tables" / "runs.csv")["agent"]) == {OWN}
    for spelling in ("reexp_pkg:Scaled", "reexp_pkg.Scaled"):
        assert cli_main(monkeypatch, "record", str(smoke), "--agent", spelling, "--task", TASK,
                        "--agent-code", "reexp_pkg:Scaled", "--out", str(tmp_path / "played.rrd")) == 0


def test_a_class_a_package_registers_by_its_re_export_is_its_entry_point_by_any_module(tmp_path, monkeypatch,
                                                                                    capsys):
    from harness import agentcode
    from harness.suite import spelled

    reexporting(tmp_path, monkeypatch, "scaled-pkg = reexp_pkg:Scaled")
    for name in ("reexp_pkg.impl:Scaled", "reexp_pkg.impl.Scaled", "reexp_pkg:Scaled", "scaled-pkg"):
        assert spelled(name) == ("scaled-pkg", "scaled-pkg")
        assert cli_main(monkeypatch, *run_args(name, tmp_path / "results"), "--dry-run") == 0
        assert re.search(rf"│ scaled-pkg\s+│ {TASK}", capsys.readouterr().out)
        assert agentcode.identity(name)["package"] == {"name": "reexp-pkg", "version": "0.2"}
    assert cli_main(monkeypatch, *run_args("scaled-pkg", tmp_path / "results")) == 0
    for name in ("reexp_pkg.impl.Scaled", "reexp_pkg.impl:Scaled", "reexp_pkg.Scaled"):
        assert cli_main(monkeypatch, "report", str(tmp_path / "results" / "smoke"), "--agents", name,
                        "--out", str(tmp_path / name), "--reps", "20") == 0
        assert set(pd.read_csv(tmp_path / name / "tables" / "runs.csv")["agent"]) == {"scaled-pkg"}


@pytest.mark.parametrize("registered, named", [
    (f"{OWN} = other_agent:Other", OWN),  # the entry point, by its name
    ("other_agent.Other = reexp_pkg:Scaled", "reexp_pkg.impl:Scaled"),  # the class it registers, by its own
])
def test_an_entry_point_named_as_another_classs_module_class_is_refused(registered, named, tmp_path, monkeypatch,
                                                                       capsys):
    reexporting(tmp_path, monkeypatch, registered)
    assert cli_main(monkeypatch, *run_args(named, tmp_path / "results"), "--dry-run") == 2
    err = capsys.readouterr().err
    point = registered.partition(" = ")[0]
    assert err.startswith(f"harness: error: agent {point!r}: the entry point of package reexp-pkg registers ")
    assert "whose results would go under the same name" in err and err.count("\n") == 1
    assert not (tmp_path / "results").exists()


def test_list_shows_a_refused_entry_point_in_one_line_beside_every_other_agent(tmp_path, monkeypatch, capsys):
    """`list` is an overview: one installed entry point refused still lists the others, and exits 0."""
    reexporting(tmp_path, monkeypatch, "other_agent.Other = reexp_pkg:Scaled\nscaled-pkg = reexp_pkg:Scaled")
    assert cli_main(monkeypatch, "list") == 0
    out = capsys.readouterr().out
    refused = [line for line in out.splitlines() if "other_agent.Other" in line]
    assert len(refused) == 1 and refused[0].startswith("  other_agent.Other refused: agent 'other_agent.Other': ")
    assert refused[0].endswith("whose results would go under the same name; register it under a name that is no "
                               "module.Class, e.g. with a '-'; see docs/agents.md")
    for name, description in (("sac", "SAC, temperature learned"), ("ddpg", "DDPG"), ("scaled-pkg", "SAC as a")):
        assert re.search(rf"^  {name}\s+{description}", out, re.MULTILINE)


def test_the_class_an_entry_point_is_named_after_keeps_its_own_name(tmp_path, monkeypatch, capsys):
    reexporting(tmp_path, monkeypatch, f"{OWN} = other_agent:Other")
    assert cli_main(monkeypatch, *run_args("reexp_pkg:Scaled", tmp_path / "results"), "--dry-run") == 0
    assert re.search(rf"│ {re.escape(OWN)}\s+│ {TASK}", capsys.readouterr().out)


MADE = '''from agents import sac


def make():
    class Made(sac.SAC):
        """SAC made by a function"""

        PARAMS = sac.PARAMS
    return Made


Made = make()
'''


def test_a_class_made_inside_a_function_has_no_name_and_is_refused(tmp_path, monkeypatch, capsys):
    (tmp_path / "made_agent.py").write_text(MADE)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "made_agent", raising=False)
    assert cli_main(monkeypatch, *run_args("made_agent:Made", tmp_path / "results"), "--dry-run") == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: agent class make.<locals>.Made of module made_agent cannot be imported "
                          "by that name") and err.count("\n") == 1


@pytest.mark.parametrize("code", ["", "no-such-agent", ":Agent"])
def test_agent_code_that_names_no_agent_is_refused_before_anything_is_imported(code, trained, monkeypatch, capsys):
    assert cli_main(monkeypatch, "record", str(trained / "smoke"), "--agent", "sac", "--task", TASK,
                    "--agent-code", code) == 2
    err = capsys.readouterr().err
    assert err.startswith("harness: error: ") and err.count("\n") == 1 and "importing" not in err
