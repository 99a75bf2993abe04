"""`precision = auto`: bf16 where the training device has native bf16 matrix units, fp32
elsewhere, made concrete by planning, so that no stored configuration, hash or loop sees `auto`.
Every test fakes the hardware, so all pass with and without AMX or a GPU."""

import json

import pytest
import torch

from conftest import cli_main
from harness import config, precision, runstate, store, suite
from harness.errors import UserError
from harness.loop import GroupSpec, RunGroup
from harness.precision import autocast
from harness.planning import plan

FLAGS = "fpu vme de pse tsc msr avx512f avx512_bf16"
SMALL = {"steps": 400, "hidden": 16}
RUN = ["run", "--suite", "smoke", "--agents", "sac", "--tasks", "cartpole-swingup", "--seeds", "1",
       "--steps", "400", "--set", "hidden=16", "--dry-run"]


def cpuinfo(tmp_path, flags: str):
    path = tmp_path / "cpuinfo"
    path.write_text("".join(f"processor\t: {n}\nmodel name\t: Xeon\nflags\t\t: {flags}\nvmx flags\t: ept\n\n"
                            for n in range(2)))
    return path


def test_a_cpu_has_native_bf16_only_with_amx_tiles(tmp_path):
    assert precision.native_bf16("cpu", cpuinfo(tmp_path, f"{FLAGS} amx_bf16 amx_tile amx_int8"))
    assert not precision.native_bf16("cpu", cpuinfo(tmp_path, FLAGS))  # avx512_bf16 is no matrix unit
    assert not precision.native_bf16("cpu", tmp_path / "no-such-file")


@pytest.mark.parametrize("capability, native", [((7, 5), False), ((8, 0), True), ((9, 0), True)])
def test_a_gpu_has_native_bf16_from_ampere_on(monkeypatch, capability, native):
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    assert precision.native_bf16("cuda") is native


def test_auto_with_cuda_needs_a_gpu_to_ask(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cfg = suite.load("smoke").config("sac", "cartpole-swingup")
    with pytest.raises(UserError, match="--set precision=bf16 or --set precision=fp32$"):
        precision.concrete(cfg, "cuda")
    pinned = {**cfg, "precision": "fp32"}
    assert precision.concrete(pinned, "cuda") is pinned


@pytest.mark.parametrize("native, expected", [(True, "bf16"), (False, "fp32")])
def test_planning_stores_and_hashes_the_concrete_precision(tmp_path, monkeypatch, native, expected):
    monkeypatch.setattr(precision, "native_bf16", lambda device: native)
    s = suite.load("smoke")
    assert s.config("sac", "cartpole-swingup", SMALL)["precision"] == "auto"
    [group] = plan(s, [0], ["sac"], ["cartpole-swingup"], SMALL, tmp_path, False, False, "cpu").groups
    assert group.config == s.config("sac", "cartpole-swingup", {**SMALL, "precision": expected})
    RunGroup(group, lambda p: None).files.write_configs(0)
    meta = json.loads((group.run_dir(0) / "config.json").read_text())
    assert meta["config"]["precision"] == expected
    assert meta["config_hash"] == config.config_hash(group.config)  # as if the suite had said `expected`


def test_a_run_stored_in_fp32_is_refused_where_auto_is_bf16_and_resumed_with_fp32(tmp_path, monkeypatch, capsys):
    s = suite.load("smoke")
    [group] = plan(s, [0], ["sac"], ["cartpole-swingup"], {**SMALL, "precision": "fp32"}, tmp_path, False, False,
                   "cpu").groups
    RunGroup(group, lambda p: None).files.write_configs(0)
    runstate.finish(group.run_dir(0), SMALL["steps"], None)

    monkeypatch.setattr(precision, "native_bf16", lambda device: True)
    assert cli_main(monkeypatch, *RUN, "--out", str(tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "(precision: 'fp32' -> 'bf16')" in err and "--force" in err, err
    assert cli_main(monkeypatch, *RUN, "--set", "precision=fp32", "--out", str(tmp_path)) == 0
    assert "sac/cartpole-swingup/seed=0: done" in capsys.readouterr().out
    assert store.read_config(group.run_dir(0))["config"]["precision"] == "fp32"


@pytest.mark.parametrize("asked, native, warned", [("bf16", False, True), ("bf16", True, False),
                                                    ("fp32", False, False), ("auto", False, False)])
def test_bf16_on_a_cpu_that_would_emulate_it_gets_a_one_line_warning(tmp_path, monkeypatch, capsys, asked, native,
                                                                     warned):
    monkeypatch.setattr(precision, "native_bf16", lambda device: native)
    assert cli_main(monkeypatch, *RUN, "--set", f"precision={asked}", "--out", str(tmp_path)) == 0
    err = capsys.readouterr().err
    assert ("many times slower than fp32" in err) is warned, err
    if warned:
        assert err.startswith("harness: warning: precision bf16 on a CPU without AMX") and err.count("\n") == 1


@pytest.mark.parametrize("native, expected", [(True, ["fp32", "bf16"]), (False, ["fp32"])])
def test_bench_measures_bf16_by_default_only_where_the_cpu_has_it(monkeypatch, native, expected):
    from harness import bench

    asked = []
    monkeypatch.setattr(precision, "native_bf16", lambda device: native)
    monkeypatch.setattr(bench, "run", lambda task, steps, sizes, precisions, rounds, show: asked.append(precisions)
                        or [])
    assert cli_main(monkeypatch, "bench") == 0
    assert asked == [expected]


def test_the_loop_refuses_an_unresolved_precision(tmp_path):
    with pytest.raises(ValueError, match="precision 'auto' reached autocast"):
        autocast({"precision": "auto"}, torch.device("cpu"))
    cfg = suite.load("smoke").config("sac", "cartpole-swingup", SMALL)
    with pytest.raises(ValueError, match="precision 'auto' reached autocast"):
        RunGroup(GroupSpec("smoke", "sac", "cartpole-swingup", [0], cfg, tmp_path), lambda p: None)


def test_list_shows_auto_and_what_it_means(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "200")
    assert cli_main(monkeypatch, "list", "--params", "sac") == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if " precision " in line)
    assert "│ auto " in row and "one of auto, fp32, bf16" in row
    assert "native bf16 matrix units" in " ".join(out.split())
