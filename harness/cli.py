"""The `harness` command line: run, list, status, record, report, seeds, export, evaluate, verify,
check-agent and bench."""

import os
import sys
import warnings
from pathlib import Path
from typing import Annotated

import typer
from typer._click.exceptions import UsageError as ClickUsageError  # typer's own click: pinned in pyproject.toml
from rich.console import Console
from rich.table import Table
from rich.text import Text

from harness import runstate, store, workdir
from harness.untrusted import shown
from harness.errors import UserError, unknown

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True,
                  help="Benchmark and reproduction harness for SAC, TD3 and DDPG on DeepMind Control.")
# Where stdout is a file or a pipe, a line as long as it needs: rich would fold tables at 80 columns.
PIPE_WIDTH = 10_000


def stdout_console() -> Console:
    """The console every command prints to: the terminal's width on a terminal, COLUMNS where it is
    set, else lines that never wrap, so that a table sent to a file or through grep keeps one row
    per line."""
    found = Console()
    return found if found.is_terminal or "COLUMNS" in os.environ else Console(width=PIPE_WIDTH)


console = stdout_console()


def parse_seeds(seeds: int | None, seed_list: str | None, default: int) -> list[int]:
    from harness.seeding import MAX_SEED
    from harness.suite import MAX_SEEDS

    if seeds is not None and seed_list is not None:
        raise UserError("give --seeds or --seed-list, not both")
    if seed_list is not None:
        try:
            out = [int(s) for s in seed_list.split(",") if s.strip()]
        except ValueError:
            raise UserError(f"--seed-list must be comma-separated integers, got {seed_list!r}") from None
        if not out or min(out) < 0 or max(out) > MAX_SEED or len(set(out)) != len(out) or len(out) > MAX_SEEDS:
            raise UserError(f"--seed-list must be 1 to {MAX_SEEDS} distinct integers in 0..{MAX_SEED}, got {seed_list!r}")
        return out
    n = default if seeds is None else seeds
    if not 1 <= n <= MAX_SEEDS:
        raise UserError(f"--seeds must be in 1..{MAX_SEEDS}, got {n}")
    return list(range(n))


def parse_sets(sets: list[str]) -> dict:
    from harness.config import parse_value

    out = {}
    for item in sets:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise UserError(f"--set takes key=value, got {item!r}")
        out[key.strip()] = parse_value(value.strip())
    return out


def pick(kind: str, given: str | None, valid: list[str], allowed: list[str] | None) -> list[str]:
    """The comma-separated names `given` (None: `valid`), each once and in `allowed` (tasks, None:
    each one `env.check_task` knows)."""
    if given is None:
        return valid
    names = [n.strip() for n in given.split(",") if n.strip()]
    if not names:
        raise UserError(f"--{kind}s names no {kind}; give a comma-separated list, e.g. {','.join(valid[:2])}")
    for n in names:
        if allowed is None:
            from harness.env import check_task
            check_task(n)
        elif n not in allowed:
            raise unknown(kind, n, allowed)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"--{kind}s names {', '.join(twice)} more than once")
    return names


def parse_pair(text: str) -> tuple[str, str]:
    """`--pair A:B` as (A, B): two agents as the report names them, which hold no ':'."""
    parts = [p.strip() for p in text.split(":")]
    if len(parts) != 2 or not all(parts):
        raise UserError(f"--pair takes A:B, two agents as the report names them (module.Class for module:Class), "
                        f"got {text!r}")
    return parts[0], parts[1]


def check_ray(address: str | None, device: str, cpus: float, gpus: float) -> None:
    """Ray is an optional extra, and it hides the GPUs from a task that asks for none."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise UserError("ray is not installed: pip install -e '.[ray]'")
    from harness.ray_executor import check_address

    check_address(address)
    if cpus <= 0 or gpus < 0:
        raise UserError(f"--ray-cpus must be positive and --ray-gpus not negative, got {cpus:g} and {gpus:g}")
    if device == "cuda" and gpus == 0:
        raise UserError("--device cuda with --executor ray needs --ray-gpus (e.g. 1, or 0.5 to share a GPU)")
    if device == "cpu" and gpus > 0:
        raise UserError("--ray-gpus needs --device cuda")


@app.command()
def run(
    suite: Annotated[str, typer.Option(help="suite name (see `harness list`) or path to a TOML file")],
    seeds: Annotated[int | None, typer.Option(help="seeds 0..N-1 (default: the suite's)")] = None,
    seed_list: Annotated[str | None, typer.Option(help="explicit seeds, e.g. 0,3,7")] = None,
    agents: Annotated[str | None, typer.Option(help="comma-separated agents (default: the suite's); an agent of "
                                                    "your own as module:Class, see docs/agents.md")] = None,
    tasks: Annotated[str | None, typer.Option(help="comma-separated tasks (any DMC domain-task, or gym:<id>)")] = None,
    steps: Annotated[int | None, typer.Option(help="environment steps per run, overriding the suite")] = None,
    set_: Annotated[list[str], typer.Option("--set", help="key=value hyperparameter override, repeatable")] = [],
    out: Annotated[str, typer.Option(help="results root; the suite's results go to OUT/<suite>/")] = "results",
    workers: Annotated[int | None, typer.Option(help="parallel run groups here (default: CPU cores)")] = None,
    device: Annotated[str, typer.Option(help="cpu or cuda")] = "cpu",
    dry_run: Annotated[bool, typer.Option(help="print the grid and what would be skipped, run nothing")] = False,
    force: Annotated[bool, typer.Option(help="re-run runs that are done, replacing their results")] = False,
    retry_failed: Annotated[bool, typer.Option(help="re-run only the runs that failed")] = False,
    executor: Annotated[str, typer.Option(help="local (a process pool here) or ray (a task per run group)")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster: 'auto' or HOST:PORT (default: RAY_ADDRESS, else "
                                                     "one `ray start`ed here, else a new local Ray)")] = None,
    ray_cpus: Annotated[float, typer.Option(help="CPUs (and torch threads) per run group under Ray")] = 1.0,
    ray_gpus: Annotated[float, typer.Option(help="GPUs per run group under Ray (with --device cuda)")] = 0.0,
) -> None:
    """Train every (agent, task, seed) of a suite that is not done yet; resumable."""
    from harness import planning, registry, runner, scheduler
    from harness import suite as suites

    if not out.strip():  # Path("") would be the working directory
        raise UserError("--out is empty; give a results folder, e.g. --out results")
    root = Path(out)
    s = suites.load(suite)
    seed_ids = parse_seeds(seeds, seed_list, s.seeds)
    if agents is not None:
        agents = ",".join(s.adopt(name.strip()) for name in agents.split(","))
    agent_names = pick("agent", agents, s.agents, [*registry.names(), *s.variants])
    task_names = pick("task", tasks, s.tasks, None)
    overrides = parse_sets(set_)
    if steps is not None:
        overrides["steps"] = steps
    if device not in ("cpu", "cuda"):
        raise UserError(f"--device must be cpu or cuda, got {device!r}")
    if executor not in ("local", "ray"):
        raise UserError(f"--executor must be local or ray, got {executor!r}")
    if executor == "ray":
        check_ray(address, device, ray_cpus, ray_gpus)
    elif device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise UserError("--device cuda: no CUDA device is available to torch here")
    n_workers = scheduler.default_workers() if workers is None else workers
    if n_workers <= 0:
        raise UserError(f"--workers must be positive, got {n_workers}")
    p = planning.plan(s, seed_ids, agent_names, task_names, overrides, root, force, retry_failed, device)

    groups, skipped = len(p.groups), len(p.skipped)
    # A line of its own, not the table's title, which would wrap at the table's width.
    console.print(f"suite {s.name}: {groups} run group{'s' if groups != 1 else ''} to train, "
                  f"{skipped} run{'s' if skipped != 1 else ''} skipped", soft_wrap=True)
    table = Table()
    for col in ("agent", "task", "seeds", "steps"):
        table.add_column(col, overflow="fold")  # a narrow terminal wraps a variant's long name, never cuts it
    for g in p.groups:
        table.add_row(g.agent, g.task, ",".join(map(str, g.seeds)), f"{g.config['steps']:,}")
    console.print(table)
    for line in p.skipped:
        console.print(f"skip {line}")
    if dry_run:
        return
    for path in planning.sweep_checkpoints(root, s.name, agent_names, task_names):
        console.print(f"removed {path}, left behind by a group whose runs are done", soft_wrap=True)
    if not p.groups:
        return
    locked = planning.prepare(p.groups, force)
    if executor == "ray":
        from harness.ray_executor import run_ray

        errors, interrupted = run_ray(p.groups, address, console, locked, ray_cpus, ray_gpus)
    else:
        errors, interrupted = scheduler.run_local(p.groups, min(n_workers, len(p.groups)), console, locked)
    console.print(f"results in {root / s.name}")
    full = [e.removeprefix(runner.DISK_FULL_MARK) for e in errors if e.startswith(runner.DISK_FULL_MARK)]
    if full:
        print(f"harness: error: {full[0]}; make space and run the same command to resume "
              "(every run keeps its last checkpoint)", file=sys.stderr)
        raise typer.Exit(1)
    if interrupted:
        console.print("stopped; run the same command again to resume")
        raise typer.Exit(130)
    failed = [f"{g.agent}/{g.task}/seed={seed}" for g in p.groups for seed in g.seeds
              if runstate.state(g.run_dir(seed)) == "failed"]
    if failed or errors:
        named = ", ".join(failed[:10]) + (f" and {len(failed) - 10} more" if len(failed) > 10 else "")
        what = f"{len(failed)} run(s) failed: {named}" if failed else f"{len(errors)} run group(s) failed"
        console.print(f"[red]{what}[/red]; see `harness status {root / s.name}`", soft_wrap=True)
        raise typer.Exit(1)


@app.command("list")
def list_(
    params: Annotated[str | None, typer.Option(help="an agent whose every key to show with its default, "
                                                    "range, meaning and source, e.g. sac")] = None,
) -> None:
    """Suites, agents with their hyperparameters, and tasks."""
    from harness import config, registry
    from harness import suite as suites
    from harness.dmc import tasks as dmc_tasks
    from harness.paramdocs import show

    if params is not None:
        table = Table("key", "default", "range", "meaning", "source")
        own_first = sorted(config.params(params).items(), key=lambda item: item[0] in config.LOOP_PARAMS)
        for key, p in own_first:
            table.add_row(key, show(p.default), p.bounds(), p.doc, p.source)
        console.print(table)
        return
    console.print("[bold]suites[/bold]")
    for name in suites.available():
        s = suites.load(name)
        console.print(f"  {name:10} {s.description}")
        for variant, v in s.variants.items():
            settings = ", ".join(f"{k} = {val!r}" for k, val in v.overrides.items())
            console.print(f"    {variant}: {v.base} with {settings}", soft_wrap=True)
    console.print("[bold]agents[/bold]")
    for name in registry.names():
        try:
            spec = registry.lookup(name)
        except UserError as e:  # an installed package's entry point: an overview still shows every other agent
            console.print(f"  {name:10} refused: {e}", markup=False, soft_wrap=True)
            continue
        console.print(f"  {name:10} {spec.description}")
        console.print("             " + " ".join(f"{k}={show(p.default)}" for k, p in spec.params.items()),
                      soft_wrap=True)
    console.print(f"  and the loop's {', '.join(config.LOOP_PARAMS)}; "
                  "`harness list --params AGENT` gives each key's range, meaning and source", soft_wrap=True)
    console.print("[bold]tasks[/bold] (any DeepMind Control domain-task, or gym:<id> of any Gymnasium "
                  "environment with Box spaces, e.g. gym:HalfCheetah-v5; docs/environments.md)")
    console.print("  " + ", ".join(dmc_tasks()))


@app.command()
def status(directory: Annotated[Path, typer.Argument(help="a suite's results folder, e.g. results/dmc5")]) -> None:
    """Done, running, failed and pending runs, with each one's last evaluation return."""
    runs = store.run_dirs(directory)
    table = Table()
    for col in ("agent", "task", "seed", "state", "step", "last eval", "note"):
        table.add_column(col, overflow="fold")  # a narrow terminal wraps a variant's long name, never cuts it
    counts: dict[str, int] = {}
    for run in runs:
        st = runstate.read(run)
        agent, task, seed = store.run_id(run)
        last = st.get("last_eval_return")
        table.add_row(agent, task, str(seed), st["state"], f"{st['step']:,}",
                      "-" if last is None else f"{last:.1f}", Text(shown(st.get("reason", ""), 80)))
        counts[st["state"]] = counts.get(st["state"], 0) + 1
    console.print(table)
    console.print(", ".join(f"{v} {k}" for k, v in sorted(counts.items())))


AGENT_CODE_HELP = ("an outside agent a run names (module:Class, or a name an installed package registers) whose "
                   "code to import: only ever the code you name here; repeatable")
ENV_CODE_HELP = ("the module of a task gym:MODULE:<id> a run names, to import for its environment: a results "
                 "folder's tasks import only the modules you name here; repeatable")


def user_envs(modules: list[str]) -> None:
    """Let the tasks `gym:<module>:<id>` of the modules the user named with --env-code make their
    environments (`workdir.named`), finding a module in the working directory as `run` does."""
    for module in modules:
        if not module.strip() or ":" in module:
            raise UserError(f"--env-code takes a module, e.g. my_envs; got {module!r}")
        workdir.name(module)


def user_agents(names: list[str]) -> dict:
    """The outside agents the user named with --agent-code, imported (and said so): the only code a
    command that rebuilds agents from a results folder may run besides the harness's own."""
    from agents import AGENTS
    from harness import registry

    for name in names:
        if name in AGENTS:
            raise UserError(f"--agent-code {name}: a built-in agent needs no --agent-code")
        registry.check_name(name)
    code = {}
    for name in names:
        print(f"harness: importing user code for agent {name} (--agent-code)", file=sys.stderr)
        code[name] = registry.lookup(name)
    return code


@app.command()
def record(
    directory: Annotated[Path, typer.Argument(help="a suite's results folder, e.g. results/smoke")],
    task: Annotated[str, typer.Option(help="the task, e.g. cartpole-swingup")],
    agent: Annotated[str | None, typer.Option(help="the agent whose saved policy to play")] = None,
    seed: Annotated[int, typer.Option(help="the run's seed")] = 0,
    step: Annotated[str, typer.Option(help="'latest' or a step at which the run saved a policy")] = "latest",
    episodes: Annotated[int, typer.Option(help="evaluation episodes to record")] = 1,
    out: Annotated[Path | None, typer.Option(help="the .rrd file (default: <run>/rollouts/step_<N>.rrd)")] = None,
    compare: Annotated[bool, typer.Option(help="every agent with a saved policy for the task and seed, "
                                               "side by side from the same initial states")] = False,
    agent_code: Annotated[list[str], typer.Option(help=AGENT_CODE_HELP)] = [],
) -> None:
    """Record evaluation episodes of a saved policy as a Rerun .rrd file (open it with `rerun FILE`)."""
    from harness import record as rec
    from harness import registry

    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    if out is not None and out.suffix != ".rrd":
        raise UserError(f"--out must name a .rrd file, got {out}")
    store.run_dirs(directory)
    n = rec.parse_step(step)
    code = user_agents(agent_code)
    if compare:
        if agent is not None:
            raise UserError("give --agent or --compare, not both")
        summary = rec.record_compare(directory, task, seed, n, out, episodes, code)
    else:
        if agent is None:
            raise UserError("give --agent A, or --compare for every agent of the task")
        # A class the user lets it import is named as `run` names its folder, from the class itself.
        name = registry.name_of(code[agent].cls) if agent in code else registry.reported(agent)
        summary = rec.record_run(rec.find_run(directory, name, task, seed), n, out, episodes, code)
    size = summary.path.stat().st_size / 1e6
    console.print(f"wrote {summary.path} ({size:.1f} MB: {summary.steps} steps, {summary.frames} camera frames, "
                  f"{summary.seconds:.1f} s)", soft_wrap=True)


@app.command()
def report(
    directories: Annotated[list[Path], typer.Argument(help="one or more suites' results folders, e.g. results/dmc5")],
    out: Annotated[str | None, typer.Option(help="output folder (default: reports/<first folder's suite>)")] = None,
    band: Annotated[str, typer.Option(help="the band of every curve: ci (95% Student-t CI of the mean), std, "
                                           "minmax (the SAC paper's shading) or none")] = "ci",
    per_seed: Annotated[bool, typer.Option(help="also draw each seed's learning curve as a thin line")] = False,
    ylim: Annotated[str, typer.Option(help="the y range of return axes: task (each panel its own) or fixed "
                                           "(0-1000, DMC's range, the same in every panel)")] = "task",
    seed: Annotated[int, typer.Option(help="random seed of the bootstrap")] = 0,
    reps: Annotated[int, typer.Option(help="bootstrap resamples")] = 2000,
    agents: Annotated[str | None, typer.Option(help="comma-separated agents to report (default: all in the "
                                                     "folders)")] = None,
    baseline: Annotated[str | None, typer.Option(help="the agent every other is compared with in the probability "
                                                      "of improvement (default: sac, where the report has it)")] = None,
    pair: Annotated[list[str], typer.Option(help="A:B, a pair to compare instead, P(A > B); repeatable")] = [],
    plot_train: Annotated[list[str], typer.Option(help="a train.parquet column to draw over steps per agent and "
                                                       "task, e.g. critic_loss; repeatable")] = [],
) -> None:
    """Tables, figures and report.md for one or more suites' results, finished or not."""
    from harness import registry
    from harness.report import write_report

    names = None if agents is None else [registry.reported(n.strip()) for n in agents.split(",") if n.strip()]
    if names == []:
        raise UserError("--agents names no agent; give a comma-separated list, e.g. sac,td3")
    if baseline is not None and pair:
        raise UserError("give --baseline or --pair, not both: the pairs named are the pairs compared")
    pairs = [tuple(registry.reported(name) for name in parse_pair(p)) for p in pair]
    baseline = None if baseline is None else registry.reported(baseline)
    if out is not None and not out.strip():  # Path("") would be the working directory
        raise UserError("--out is empty; give a folder for the report, e.g. --out reports/dmc5")
    target = Path(out) if out is not None else Path("reports") / directories[0].resolve().name
    for directory in directories:
        # Its own results folder is where a committed report goes; its runs are no place for one.
        if target.resolve().is_relative_to((directory / "runs").resolve()):
            raise UserError(f"--out {target} is inside the runs of {directory}; give a folder outside "
                            f"{directory / 'runs'}")
    path = write_report(directories, target, band=band, per_seed=per_seed, seed=seed, reps=reps, ylim=ylim,
                        agents=names, baseline=baseline, pairs=pairs or None, plot_train=plot_train)
    console.print(f"report in {path}")


@app.command()
def seeds(
    directory: Annotated[Path, typer.Argument(help="a suite's results folder, e.g. reports/dmc5-100k")],
    a: Annotated[str, typer.Option("--a", help="agent A, e.g. sac")],
    b: Annotated[str, typer.Option("--b", help="agent B, e.g. td3")],
    task: Annotated[str | None, typer.Option(help="one task (default: every task both have)")] = None,
    delta: Annotated[float | None, typer.Option(help="the difference of mean returns to detect "
                                                     "(default: the one observed)")] = None,
) -> None:
    """How many seeds A against B needs: each mean's 95% CI half-width at 3, 5, 10 and 20 seeds, and the
    seeds per arm for 80% power with Welch's test, with a bootstrap interval."""
    from harness import registry
    from harness.seedcount import compare

    for line in compare(directory, registry.reported(a), registry.reported(b), task, delta):
        console.print(line, markup=False, highlight=False, soft_wrap=True)


@app.command()
def export(
    directory: Annotated[Path, typer.Argument(help="a suite's results folder, e.g. results/dmc5")],
    dest: Annotated[Path, typer.Argument(help="where to copy them, e.g. reports/dmc5-100k")],
    partial: Annotated[bool, typer.Option(help="also runs stopped part-way (their status says interrupted at step "
                                               "N): their evaluations so far, to commit at a working stop")] = False,
    agent_code: Annotated[list[str], typer.Option(help=AGENT_CODE_HELP)] = [],
    env_code: Annotated[list[str], typer.Option(help=ENV_CODE_HELP)] = [],
) -> None:
    """Copy done runs' config, status, evaluation and training files to DEST (a folder to commit), with
    each run's final policy as its actor's weights (policy/step_<N>.safetensors); checkpoints, the
    runs' own policy files and recordings stay behind; an outside agent's policy only with --agent-code.
    Safe to repeat as more runs finish."""
    from harness import policy

    if dest.resolve() == directory.resolve():
        raise UserError(f"{dest} is the results folder itself; give another folder")
    if dest.resolve().is_relative_to(directory.resolve()):
        raise UserError(f"{dest} is inside the results folder {directory}; give a folder outside it")
    if directory.resolve().is_relative_to(dest.resolve()):
        raise UserError(f"{dest} holds the results folder {directory}; give a folder outside it")
    code = user_agents(agent_code)
    user_envs(env_code)

    def kept(run: Path) -> bool:
        st = runstate.read(run)
        stopped = st["state"] in ("pending", "interrupted") and st["step"] > 0  # stopped, or killed, part-way
        return st["state"] == "done" or (partial and stopped)

    policies = []

    def add_policy(run: Path, target: Path) -> None:
        if runstate.state(run) == "done" and (path := policy.export(run, target, code)):
            policies.append(path)

    copied, left = store.export_done(directory, dest, kept, add_policy)
    if not copied:
        hint = "" if partial else " (--partial also takes runs stopped part-way)"
        console.print(f"nothing copied: no run under {directory} is done with all its files ({len(left)} left "
                      f"out){hint}; {dest} is as it was", soft_wrap=True)
        return
    done = [run for run in copied if runstate.state(run) == "done"]
    size = sum(f.stat().st_size for run in copied for f in run.rglob("*") if f.is_file()) / 1e6
    stopped = f" and {len(copied) - len(done)} partial (stopped part-way)" if partial else ""
    console.print(f"copied {len(done)} done runs{stopped} ({size:.1f} MB) with {len(policies)} final policies to "
                  f"{dest}; left out {len(left)} not done", soft_wrap=True)


@app.command()
def evaluate(
    directory: Annotated[Path, typer.Argument(help="a results or exported report folder, e.g. reports/dmc5-500k")],
    episodes: Annotated[int | None, typer.Option(help="episodes per policy (default: each run's eval_episodes, "
                                                      "which replays its final evaluation)")] = None,
    agents: Annotated[str | None, typer.Option(help="comma-separated agents (default: all with a policy)")] = None,
    tasks: Annotated[str | None, typer.Option(help="comma-separated tasks (default: all)")] = None,
    seeds: Annotated[str | None, typer.Option(help="comma-separated seeds, e.g. 0,3 (default: all)")] = None,
    out: Annotated[Path | None, typer.Option(help="the .parquet file (default: DIRECTORY/evaluate.parquet)")] = None,
    agent_code: Annotated[list[str], typer.Option(help=AGENT_CODE_HELP)] = [],
    env_code: Annotated[list[str], typer.Option(help=ENV_CODE_HELP)] = [],
) -> None:
    """Play saved policies' deterministic action again, without training, from the initial states of
    their run's final evaluation on: one parquet row per episode."""
    from harness import evaluate as ev
    from harness import registry
    from harness.env import check_task

    if episodes is not None and episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    target = out if out is not None else directory / "evaluate.parquet"
    if target.suffix != ".parquet":
        raise UserError(f"--out must name a .parquet file, got {target}")
    names = {flag: None if given is None else [n.strip() for n in given.split(",") if n.strip()]
             for flag, given in (("agents", agents), ("tasks", tasks), ("seeds", seeds))}
    for flag, listed in names.items():
        if listed == []:
            raise UserError(f"--{flag} names nothing; give a comma-separated list")
    try:
        seed_ids = None if names["seeds"] is None else [int(s) for s in names["seeds"]]
    except ValueError:
        raise UserError(f"--seeds must be comma-separated integers, got {seeds!r}") from None
    if names["agents"] is not None:
        names["agents"] = [registry.reported(name) for name in names["agents"]]
    for task in names["tasks"] or []:
        check_task(task)
    user_envs(env_code)
    rows, without = ev.evaluate_folder(directory, episodes, names["agents"], names["tasks"], seed_ids,
                                       user_agents(agent_code))
    store.write_rows(target, rows, store.POLICY_EVAL_SCHEMA)
    table = Table("agent", "task", "seed", "step", "episodes", "mean return", "the run's own episodes")
    for r in ev.summary(rows):
        same = "-" if not r["compared"] else (f"{r['compared']} identical" if r["gap"] == 0
                                               else f"{r['compared']} differ by up to {r['gap']:.3g}")
        table.add_row(r["agent"], r["task"], str(r["seed"]), f"{r['step']:,}", str(r["episodes"]),
                      f"{r['mean']:.1f}", same)
    console.print(table)
    console.print(f"wrote {target} ({len(rows)} episodes)" + (f"; {without} runs without a saved policy left out"
                                                            if without else ""), soft_wrap=True)


@app.command()
def verify(
    directory: Annotated[Path, typer.Argument(help="a suite's results folder, e.g. reports/dmc5-100k")],
    steps: Annotated[int, typer.Option(help="re-train each run to this step (at most its own steps, else down "
                                            "to one of its evaluations) and compare its rows up to it")] = 20_000,
    runs: Annotated[str | None, typer.Option(help="comma-separated AGENT/TASK/SEED of the runs to verify, "
                                                  "wildcards allowed, e.g. sac/*/0 (default: every run)")] = None,
    out: Annotated[Path | None, typer.Option(help="also write the outcomes to this .csv or .json file")] = None,
) -> None:
    """Re-train the first steps of runs with the code of the commit each records, and compare their
    evaluations bit for bit: exit 1 where they differ on a machine like the run's."""
    from harness import verify as v

    if out is not None and out.suffix not in (".csv", ".json"):
        raise UserError(f"--out must name a .csv or .json file, got {out}")
    patterns = None if runs is None else [p.strip() for p in runs.split(",") if p.strip()]
    if patterns == []:
        raise UserError("--runs names no run; give AGENT/TASK/SEED, e.g. sac/cartpole-swingup/0")
    outcomes = v.verify(directory, steps, patterns, lambda line: console.print(line, soft_wrap=True))
    table = Table(title=f"{directory}: {len(outcomes)} run{'s' if len(outcomes) != 1 else ''} re-trained and compared")
    for col in ("run", "commit", "trained with", "to step", "machine", "result", "first difference",
                "rows differing", "train differs from"):
        table.add_column(col, overflow="fold")
    for o in outcomes:
        if o.column is not None:
            rel = "" if o.rel_diff is None else f", {o.rel_diff:.3g} relative"
            first = (f"step {o.step:,}, episode {o.episode}, {o.column}: {o.committed!r} committed, "
                     f"{o.retrained!r} re-trained (|Δ| {o.abs_diff:.3g}{rel}; largest |Δ return| "
                     f"{o.max_abs_return_diff:.3g})")
        else:
            first = o.reason or "-"
        table.add_row(o.run, o.commit[:7], o.trained, f"{o.steps:,}", o.machine, o.result, first,
                      "-" if o.rows is None else f"{o.rows_differing}/{o.rows}",
                      "-" if o.train_first_step is None else f"step {o.train_first_step:,}")
    console.print(table)
    if out is not None:
        v.write(out, outcomes)
        console.print(f"outcomes in {out}")
    if any(o.result == "FAIL" for o in outcomes):
        raise typer.Exit(1)


@app.command("check-agent")
def check_agent(
    name: Annotated[str, typer.Argument(help="the agent: a built-in one, module:Class, or a name an installed "
                                             "package registers")],
    task: Annotated[str | None, typer.Option(help="the task it trains on (default: reacher-easy, two action "
                                                  "dimensions)")] = None,
) -> None:
    """Check in a minute or two that an agent keeps what docs/agents.md says every agent must: documented
    shapes, finite losses, a seed's numbers the same alone and in a group, and an exact resume; exit 1
    where one fails."""
    from harness import conformance, registry
    from harness.env import check_task

    task = check_task(task or conformance.TASK)
    import torch

    torch.set_num_threads(1)  # as a worker of `run` trains
    results = conformance.check(name, task, lambda line: console.print(line, soft_wrap=True))
    table = Table(title=f"check-agent {registry.reported(name)} on {task}")
    for col in ("property", "result", "first difference, or what was tried"):
        table.add_column(col, overflow="fold")
    for r in results:
        table.add_row(r.name, "pass" if r.passed else "[red]FAIL[/red]", r.detail)
    console.print(table)
    if not all(r.passed for r in results):
        raise typer.Exit(1)


@app.command()
def bench(
    task: Annotated[str, typer.Option(help="the task every side trains on")] = "cartpole-swingup",
    steps: Annotated[int, typer.Option(help="timed environment steps per measurement (whole episodes)")] = 2000,
    seeds: Annotated[str, typer.Option(help="seeds per group of ours, comma-separated: 1,2,5,10,20 shows cost growth")] = "1,5",
    precision: Annotated[str | None, typer.Option(help="our precisions, comma-separated (default: fp32, and bf16 "
                                                       "where this CPU has AMX bf16 units)")] = None,
    rounds: Annotated[int, typer.Option(help="how many times to alternate the measurements")] = 1,
) -> None:
    """Environment steps/s of our SAC groups against Stable-Baselines3's and SBX's SAC, one core each."""
    from harness import bench as b
    from harness.dmc import split_task

    split_task(task)
    try:
        sizes = [int(x) for x in seeds.split(",")]
    except ValueError:
        raise UserError(f"--seeds must be comma-separated group sizes, e.g. 1,5, got {seeds!r}") from None
    from harness import precision as arithmetic  # the option `precision` takes the module's name here

    if precision is None:
        precisions = ["fp32", "bf16"] if arithmetic.native_bf16("cpu") else ["fp32"]
    else:
        precisions = [p.strip() for p in precision.split(",")]
    if bad := [p for p in precisions if p not in ("fp32", "bf16")]:
        raise UserError(f"--precision takes fp32 and/or bf16, got {', '.join(bad)}")
    if "bf16" in precisions:
        arithmetic.warn_if_emulated("bf16", "cpu")
    if min(sizes) <= 0 or rounds <= 0:
        raise UserError("--seeds and --rounds must be positive")

    def show(name: str, row: dict) -> None:
        extra = f"  update {row['update_ms']:.1f} ms, loop overhead {row['overhead']:.0%}" if "update_ms" in row else ""
        console.print(f"{name}: {row['steps_per_s']:.0f} env steps/s{extra}")

    summary = b.run(task, steps, sizes, precisions, rounds, show)
    table = Table(title=f"SAC on {task}, 2x256, batch 256, 1 update per step, every side on one core, "
                        f"{rounds} round{'s' if rounds > 1 else ''}")
    for col in ("", "env steps/s (sum over seeds)", "× SB3", "× SBX", "ms per update", "per seed", "loop overhead"):
        table.add_column(col)
    for row in summary:
        table.add_row(row["name"], f"{row['steps_per_s']:.0f}", f"{row['x_sb3']:.2f}", f"{row['x_sbx']:.2f}",
                      f"{row['update_ms']:.1f}" if "update_ms" in row else "-",
                      f"{row['update_ms'] / row['seeds']:.2f}" if "update_ms" in row else "-",
                      f"{row['overhead']:.0%}" if "overhead" in row else "-")
    console.print(table)


def one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning on one line, also one from a library whose text runs over several (torch's)."""
    print(f"harness: warning: {' '.join(str(message).split())}", file=sys.stderr)


def main() -> None:
    global console
    console = stdout_console()  # for the stdout of this call, which a caller in-process may have redirected
    warnings.showwarning = one_line_warning
    # Only the modules of names the user gives (agents, tasks, --agent-code, --env-code) are looked for in
    # the working directory, as `python -m` would find them, and no other import (`harness.workdir`).
    workdir.search(os.getcwd())
    try:
        code = app(standalone_mode=False, prog_name="harness")
    except ClickUsageError as e:  # a missing or malformed option: one line, like every user mistake
        if type(e).__name__ == "NoArgsIsHelpError":  # `harness` alone: its help, as --help gives
            print(e.ctx.get_help())
            sys.exit(2)
        see = f" (see '{e.ctx.command_path} --help')" if e.ctx else ""
        print(f"harness: error: {e.format_message().rstrip('.')}{see}", file=sys.stderr)
        sys.exit(2)
    except typer.Abort:
        print("harness: interrupted", file=sys.stderr)
        sys.exit(130)
    except UserError as e:
        print(f"harness: error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("harness: interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
