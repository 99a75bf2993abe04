"""The command line end to end, on a tiny slice of the smoke suite."""

import json
import re
import shutil

import pandas as pd
import pytest

from conftest import TINY_RUN, cli_main
from harness import runstate, store

def one_line_error(capsys, *expected: str) -> None:
    err = capsys.readouterr().err
    assert all(text in err for text in expected), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_run_writes_every_file_of_the_layout(tiny_run):
    out, printed = tiny_run
    assert "eval at 400" in printed
    for agent in ("sac", "td3"):
        for seed in (0, 1):
            run = store.run_dir(out, "smoke", agent, "cartpole-swingup", seed)
            evals = pd.read_parquet(run / "evals.parquet")
            assert evals["step"].dtype == "int64" and evals["return"].dtype == "float64"
            assert sorted(evals["step"].unique()) == [0, 200, 400]
            assert len(evals) == 3 * 2  # 3 evaluations of eval_episodes=2
            train = pd.read_parquet(run / "train.parquet")
            assert list(train["step"]) == [100, 200, 300, 400]
            assert train["critic_loss"].notna().sum() == 3  # no updates before init_steps
            cfg = json.loads((run / "config.json").read_text())
            assert cfg["config"]["steps"] == 400 and cfg["seed"] == seed and len(cfg["config_hash"]) == 16
            assert cfg["versions"]["torch"] and cfg["protocol"]["eval_episodes"] == 2
            assert json.loads((run / "status.json").read_text())["state"] == "done"
            assert (run / "policy" / "step_400.pt").exists()
            assert (run / "rollouts" / "step_400.rrd").stat().st_size > 10_000
        assert store.log_path(out, "smoke", agent, "cartpole-swingup").read_text().count("eval at") == 3
    assert not list((out / "smoke" / "checkpoints").iterdir())
    assert len(store.load(out / "smoke")) == 2 * 2 * 6


def test_rerun_skips_done_runs(tiny_run, monkeypatch, capsys):
    out, _ = tiny_run
    assert cli_main(monkeypatch, "run", *TINY_RUN, "--out", str(out)) == 0
    printed = capsys.readouterr().out
    assert "0 run groups to train, 4 runs skipped" in " ".join(printed.split())
    assert printed.count(": done") == 4


def test_retry_failed_says_which_runs_it_leaves(tmp_path, monkeypatch, capsys):
    runstate.crash(store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 0), "RuntimeError: boom")
    runstate.queue(store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 1))
    args = ["run", "--suite", "smoke", "--agents", "sac", "--tasks", "cartpole-swingup", "--seeds", "3"]
    assert cli_main(monkeypatch, *args, "--retry-failed", "--dry-run", "--out", str(tmp_path)) == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert "1 run group to train, 2 runs skipped" in printed
    assert "sac/cartpole-swingup/seed=1: pending, not failed (--retry-failed trains only failed runs)" in printed
    assert "sac/cartpole-swingup/seed=2: unknown, not failed" in printed  # never started


def test_changed_config_is_refused_with_the_difference(tiny_run, monkeypatch, capsys):
    out, _ = tiny_run
    assert cli_main(monkeypatch, "run", *TINY_RUN, "--set", "lr=0.001", "--out", str(out)) == 2
    one_line_error(capsys, "lr: 0.0003 -> 0.001", "--force")


def test_status_lists_every_run(tiny_run, monkeypatch, capsys):
    out, _ = tiny_run
    assert cli_main(monkeypatch, "status", str(out / "smoke")) == 0
    assert "4 done" in capsys.readouterr().out


def test_status_in_a_narrow_terminal_keeps_every_name_whole(tmp_path, monkeypatch, capsys):
    # Sweep members differ only at the end of their names; cut to "sac-fixed.alpha…" they are one.
    from harness import runstate, store

    agents = ["sac-fixed.alpha-0.001.tau-0.005", "sac-fixed.alpha-0.003.tau-0.005"]
    for agent in agents:
        run = store.run_dir(tmp_path, "alpha", agent, "cheetah-run", 0)
        run.mkdir(parents=True)
        runstate.queue(run)
    monkeypatch.setenv("COLUMNS", "60")
    assert cli_main(monkeypatch, "status", str(tmp_path / "alpha")) == 0
    cells = "".join(line.split("│")[1].strip() for line in capsys.readouterr().out.splitlines() if "│" in line)
    assert all(agent in cells for agent in agents), cells


def test_export_copies_done_runs_results_and_final_policies(tiny_run, tmp_path, monkeypatch, capsys):
    out, _ = tiny_run
    suite_dir = tmp_path / "smoke"
    shutil.copytree(out / "smoke", suite_dir)
    unfinished = store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 1)
    runstate.stop(unfinished, 200, None)
    dest = tmp_path / "committed"

    assert cli_main(monkeypatch, "export", str(suite_dir), str(dest)) == 0
    printed = capsys.readouterr().out
    assert "copied 3 done runs" in printed and "with 3 final policies" in printed
    assert "left out 1 not done" in printed
    copied = sorted(p.relative_to(dest) for p in dest.rglob("*") if p.is_file())
    files = {*store.RESULT_FILES, *store.LATER_FILES, "step_400.safetensors"}  # the final policy's actor
    assert len(copied) == 3 * len(files) and {p.name for p in copied} == files
    assert not (dest / unfinished.relative_to(suite_dir)).exists()
    run = store.run_dir(tmp_path, "smoke", "td3", "cartpole-swingup", 0)
    pd.testing.assert_frame_equal(pd.read_parquet(dest / run.relative_to(suite_dir) / "evals.parquet"),
                                  pd.read_parquet(run / "evals.parquet"))
    assert cli_main(monkeypatch, "export", str(tmp_path / "nothing"), str(dest)) == 2

    # Copied back into a new results root (the machine that trained them is gone), the exported
    # runs count as done and the same command would train only the one that was not exported.
    capsys.readouterr()
    shutil.copytree(dest / "runs", tmp_path / "again" / "smoke" / "runs")
    assert cli_main(monkeypatch, "run", *TINY_RUN, "--out", str(tmp_path / "again"), "--dry-run") == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert "1 run group to train, 3 runs skipped" in printed and printed.count(": done") == 3


def stopped_copy(tiny_run, tmp_path, step: int):
    """A copy of the tiny run's suite folder whose sac seed 1 reads as stopped at `step`: the folder,
    that run, and where to export it."""
    suite_dir = tmp_path / "smoke"
    shutil.copytree(tiny_run[0] / "smoke", suite_dir)
    stopped = store.run_dir(tmp_path, "smoke", "sac", "cartpole-swingup", 1)
    runstate.stop(stopped, step, None)
    return suite_dir, stopped, tmp_path / "committed"


def test_export_partial_also_copies_stopped_runs_marked_so_without_a_policy(tiny_run, tmp_path, monkeypatch, capsys):
    suite_dir, stopped, dest = stopped_copy(tiny_run, tmp_path, 200)
    assert cli_main(monkeypatch, "export", str(suite_dir), str(dest), "--partial") == 0
    printed = " ".join(capsys.readouterr().out.split())
    assert "copied 3 done runs and 1 partial (stopped part-way)" in printed and "with 3 final policies" in printed
    copy = dest / stopped.relative_to(suite_dir)
    assert runstate.read(copy)["step"] == 200 and "interrupted at step 200" in runstate.read(copy)["reason"]
    assert not (copy / "policy").exists()
    pd.testing.assert_frame_equal(pd.read_parquet(copy / "evals.parquet"), pd.read_parquet(stopped / "evals.parquet"))


def test_export_keeps_a_further_copy_of_a_run_over_its_restart_from_step_0(tiny_run, tmp_path, monkeypatch, capsys):
    suite_dir, run, dest = stopped_copy(tiny_run, tmp_path, 400)
    assert cli_main(monkeypatch, "export", str(suite_dir), str(dest), "--partial") == 0
    copy = dest / run.relative_to(suite_dir)
    committed = pd.read_parquet(copy / "evals.parquet")
    full = pd.read_parquet(run / "evals.parquet")
    assert committed["step"].max() == 400

    # Its machine lost, the run starts again from step 0 and has evaluated only step 0 at the next stop.
    full[full["step"] == 0].to_parquet(run / "evals.parquet", index=False)
    runstate.stop(run, 100, None)
    capsys.readouterr()
    assert cli_main(monkeypatch, "export", str(suite_dir), str(dest), "--partial") == 0
    assert re.search(r"evaluated to step 400 and .* only to step 0; the further copy is kept",
                     " ".join(capsys.readouterr().err.split()))
    pd.testing.assert_frame_equal(pd.read_parquet(copy / "evals.parquet"), committed)
    assert runstate.read(copy)["step"] == 400

    # Once the restart is as far, its copy replaces the earlier one.
    full.to_parquet(run / "evals.parquet", index=False)
    runstate.finish(run, 400, None)
    assert cli_main(monkeypatch, "export", str(suite_dir), str(dest)) == 0
    assert runstate.read(copy)["state"] == "done"


@pytest.mark.parametrize("inside", ["runs", "runs/agent=sac/task=cartpole-swingup/seed=0"])
def test_export_into_its_own_source_is_refused_and_writes_nothing(tiny_run, tmp_path, monkeypatch, capsys, inside):
    out, _ = tiny_run
    suite_dir = tmp_path / "smoke"
    shutil.copytree(out / "smoke", suite_dir)
    before = sorted(p.relative_to(suite_dir) for p in suite_dir.rglob("*"))
    assert cli_main(monkeypatch, "export", str(suite_dir), str(suite_dir / inside), "--partial") == 2
    one_line_error(capsys, "is inside the results folder")
    assert sorted(p.relative_to(suite_dir) for p in suite_dir.rglob("*")) == before


def test_dry_run_writes_nothing(tmp_path, monkeypatch, capsys):
    assert cli_main(monkeypatch, "run", "--suite", "dmc5", "--seeds", "5", "--dry-run", "--out", str(tmp_path)) == 0
    assert "20 run groups to train" in " ".join(capsys.readouterr().out.split())
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args, message", [
    (["run", "--suite", "nope"], "unknown suite 'nope'"),
    (["run", "--suite", "smoke", "--agents", "sacc"], "did you mean sac"),
    (["run", "--suite", "smoke", "--tasks", "walker-rn"], "did you mean walker-run"),
    (["run", "--suite", "smoke", "--set", "lrr=1"], "did you mean lr"),
    (["run", "--suite", "smoke", "--set", "steps"], "--set takes key=value"),
    (["run", "--suite", "smoke", "--steps", "0"], "steps must be in [1, 100,000,000], got 0"),
    (["run", "--suite", "smoke", "--seeds", "-1"], "--seeds must be in 1..1000"),
    (["run", "--suite", "smoke", "--seed-list", "0,x"], "comma-separated integers"),
    (["run", "--suite", "smoke", "--set", "batch_size=1.5"], "batch_size must be int"),
    (["run", "--suite", "smoke", "--device", "tpu"], "--device must be cpu or cuda"),
    (["status", "/nonexistent/dir"], "no runs under"),
    # What the command line's parser refuses, before any command runs.
    (["run", "--suite", "smoke", "--steps", "many"], "Invalid value for '--steps'"),
    (["run", "--suite", "smoke", "--sedes", "2"], "No such option: --sedes"),
    (["seeds", "reports/dmc5-100k", "--a", "sac"], "Missing option '--b' (see 'harness seeds --help')"),
    (["status"], "Missing argument"),
])
def test_user_mistakes_are_one_line_and_exit_2(tmp_path, monkeypatch, capsys, args, message):
    assert cli_main(monkeypatch, *args, *(["--out", str(tmp_path)] if args[0] == "run" else [])) == 2
    one_line_error(capsys, message)
    assert not any(tmp_path.iterdir())


def test_unwritable_results_folder(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli_main(monkeypatch, "run", *TINY_RUN, "--out", str(blocker)) == 2
    assert "cannot write results" in capsys.readouterr().err


@pytest.mark.slow  # trains sac's half of the tiny slice again
def test_force_replaces_runs_with_the_new_configuration(tiny_run, tmp_path, monkeypatch, capsys):
    out = tmp_path / "results"
    shutil.copytree(tiny_run[0], out)  # a copy: the other tests see the shared run as it was trained
    sac_only = [arg if arg != "sac,td3" else "sac" for arg in TINY_RUN]
    assert cli_main(monkeypatch, "run", *sac_only, "--set", "lr=0.001", "--force", "--out", str(out)) == 0, \
        capsys.readouterr()
    for seed in (0, 1):
        run = store.run_dir(out, "smoke", "sac", "cartpole-swingup", seed)
        assert json.loads((run / "config.json").read_text())["config"]["lr"] == 0.001
        assert json.loads((run / "status.json").read_text())["state"] == "done"
        assert sorted(pd.read_parquet(run / "evals.parquet")["step"].unique()) == [0, 200, 400]
        assert not (run / "lock.json").exists()
    untouched = store.run_dir(out, "smoke", "td3", "cartpole-swingup", 0)  # not named, so not replaced
    assert json.loads((untouched / "config.json").read_text())["config"]["lr"] == 0.0003


def test_a_run_whose_output_goes_to_a_file_logs_each_groups_progress_and_time_left(tmp_path, monkeypatch):
    import io

    from rich.console import Console

    from harness import display
    from harness.loop import GroupSpec, Progress

    clock = [1000.0]
    monkeypatch.setattr(display.time, "time", lambda: clock[0])
    spec = GroupSpec("alpha", "sac", "walker-run", [0, 1], {"steps": 100_000}, tmp_path)
    log = io.StringIO()
    with display.Display([spec], Console(file=log, width=200), []) as d:
        d.show(Progress(spec.name, 20_000, 100_000, 15.0))
        clock[0] += 600  # 6,000 steps in 10 minutes: 10 steps/s, 74,000 steps left
        d.show(Progress(spec.name, 26_000, 100_000, 12.0))
        d.tick()
        clock[0] += 60  # within PLAIN_EVERY_S of the last line: none
        d.show(Progress(spec.name, 26_600, 100_000, 12.0))
        d.tick()
        clock[0] += 540  # the rate since the last line, not since the start: 9,000 steps in 10 minutes
        d.show(Progress(spec.name, 35_000, 100_000, 12.0))
        d.tick()
    lines = [line for line in log.getvalue().splitlines() if "min left" in line]
    assert len(lines) == 2, log.getvalue()
    assert f"{spec.name}: step 26,000 of 100,000, 10.0 steps/s, about 123 min left" in lines[0]
    assert f"{spec.name}: step 35,000 of 100,000, 15.0 steps/s, about 72 min left" in lines[1]


def test_output_to_a_file_is_plain_lines_each_said_once(tmp_path):
    import io

    from rich.console import Console

    from harness import display
    from harness.loop import GroupSpec, Progress

    spec = GroupSpec("smoke", "sac", "cartpole-swingup", [0], {"steps": 30_000}, tmp_path)
    log = io.StringIO()
    with display.Display([spec], Console(file=log), []) as d:  # a file: no terminal
        d.show(Progress(spec.name, 10_000, 30_000, 157.0))
        d.show(Progress(spec.name, 10_000, 30_000, 157.0, 12.5, event="eval at 10000: 12.5"))
        d.show(Progress(spec.name, 30_000, 30_000, 157.0, event="done"))
        d.fail("td3/cartpole-swingup: RuntimeError: [red] is not a style here")
    lines = log.getvalue().splitlines()
    assert [line[20:] for line in lines] == ["sac/cartpole-swingup: eval at 10000: 12.5", "sac/cartpole-swingup: done",
                                             "failed td3/cartpole-swingup: RuntimeError: [red] is not a style here"]
    assert all(re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d ", line[:20]) for line in lines)


def test_the_bars_show_the_rate_each_group_last_measured_and_their_sum(tmp_path):
    import io

    from rich.console import Console

    from harness import display
    from harness.loop import GroupSpec, Progress

    specs = [GroupSpec("smoke", agent, "cartpole-swingup", [0], {"steps": 30_000}, tmp_path)
             for agent in ("sac", "td3")]
    with display.Display(specs, Console(file=io.StringIO(), force_terminal=True), []) as d:
        d.show(Progress(specs[0].name, 10_000, 30_000, None, 1.0, event="eval at 0: 1.0"))  # nothing measured yet
        d.show(Progress(specs[0].name, 10_000, 30_000, 157.0))
        d.show(Progress(specs[1].name, 20_000, 30_000, 100.0))
        d.show(Progress(specs[0].name, 10_000, 30_000, 157.0, 12.5, event="eval at 10000: 12.5"))
        d.tick()
        shown = {task.description: task.fields["sps"] for task in d.bar.tasks}
    assert shown == {"[bold]all 2 groups": 257.0, "sac/cartpole-swingup seeds 0": 157.0,
                     "td3/cartpole-swingup seeds 0": 100.0}


def test_a_groups_log_gives_the_rate_the_loop_measured_on_every_line(tmp_path, monkeypatch):
    from harness import runner
    from harness.loop import GroupSpec, Progress

    def train_group(spec, report, should_stop):
        report(Progress(spec.name, 0, 600, None, 1.0, event="eval at 0: 1.0"))  # nothing measured yet
        report(Progress(spec.name, 300, 600, 157.0))  # within 30 s of the line before: not a line of its own
        report(Progress(spec.name, 300, 600, 157.0, 2.0, event="eval at 300: 2.0"))
        report(Progress(spec.name, 600, 600, 157.0, event="done"))

    monkeypatch.setattr(runner, "train_group", train_group)
    spec = GroupSpec("smoke", "sac", "cartpole-swingup", [0], {"steps": 600}, tmp_path)
    assert runner.run_group(spec, lambda p: None, lambda: False) is None
    rates = re.findall(r" sps=(\S+) ", store.log_path(tmp_path, "smoke", "sac", "cartpole-swingup").read_text())
    assert rates == ["-", "157", "157"]


def test_tables_sent_to_a_pipe_keep_a_row_on_one_line(tmp_path, monkeypatch, capsys):
    name = "sac-with-a-name-long-enough-to-be-folded-at-eighty-columns-in-a-pipe"
    (tmp_path / "long.toml").write_text(f'agents = ["sac"]\ntasks = ["cartpole-swingup"]\n'
                                        f'[variant.{name}]\nbase = "sac"\nlr = 1e-3\n')
    args = ["run", "--suite", str(tmp_path / "long.toml"), "--out", str(tmp_path / "out"), "--dry-run"]
    monkeypatch.delenv("COLUMNS", raising=False)
    assert cli_main(monkeypatch, *args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "suite long: 2 run groups to train, 0 runs skipped" in lines
    assert any(name in line and "cartpole-swingup" in line for line in lines)
    monkeypatch.setenv("COLUMNS", "80")  # a width the user asks for is kept
    assert cli_main(monkeypatch, *args) == 0
    assert not any(name in line for line in capsys.readouterr().out.splitlines())
