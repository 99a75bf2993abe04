"""Run the groups of a suite as Ray tasks, one task per group, with the local executor's display.

Only small Progress records travel through Ray. Results, checkpoints and logs are written by
the tasks straight into the results folder, which must therefore be one filesystem that every
node shares; a task whose worker or node is lost is retried by Ray and resumes from the
group's last checkpoint there.
"""

import logging
import os
import signal
import socket
import time
import uuid
from dataclasses import replace
from pathlib import Path

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from rich.console import Console

from harness import lock, runner, runstate, scheduler, workdir
from harness.display import Display
from harness.errors import UserError
from harness.loop import GroupSpec
from harness.loop import Progress as LoopProgress

MAX_RETRIES = 3  # times Ray reruns a group whose worker or node was lost; each run resumes from its checkpoint


@ray.remote(num_cpus=0)
class Board:
    """Progress records from the tasks to the driver, and the driver's request to stop back."""

    def __init__(self) -> None:
        self.records: list[LoopProgress] = []
        self.stop = False

    def put(self, p: LoopProgress) -> bool:
        self.records.append(p)
        return self.stop

    def take(self) -> list[LoopProgress]:
        records, self.records = self.records, []
        return records

    def request_stop(self) -> None:
        self.stop = True


class Relay:
    """A Ray task's channel to the driver: forwards progress to the board and brings back the
    driver's stop request."""

    def __init__(self, board: "ray.actor.ActorHandle") -> None:
        self.board = board
        self.stop_requested = False

    def put(self, p: LoopProgress) -> None:
        try:
            stop = ray.get(self.board.put.remote(p))
        except ray.exceptions.RayActorError:
            # The driver is gone (the board lives on its node): like a local worker whose parent
            # died, stop writing files that the next `harness run` will own.
            os._exit(1)
        self.stop_requested = self.stop_requested or stop

    def should_stop(self) -> bool:
        return self.stop_requested


@ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)
def train_task(spec: GroupSpec, board: "ray.actor.ActorHandle", threads: int,
               searched: tuple[str, list[str]] | None) -> str | None:
    """Train one group in a Ray worker with the local workers' log and failure handling, finding
    user-named modules where the driver does (`harness.workdir`)."""
    import torch

    torch.set_num_threads(threads)
    if searched is not None:
        workdir.search(*searched)
    relay = Relay(board)
    return runner.run_group(spec, relay.put, relay.should_stop)


@ray.remote(num_cpus=0)
def probe_task(driver_file: str, worker_file: str) -> tuple[str, str | None]:
    """On one node: read the driver's probe file and write one back; returns (host, problem)."""
    host = socket.gethostname()
    try:
        token = Path(driver_file).read_text()
    except OSError as e:
        return host, f"do not see a file the driver wrote there ({e.strerror})"
    try:
        Path(worker_file).write_text(token)
    except OSError as e:
        return host, f"cannot write there ({e.strerror})"
    return host, None


def check_address(address: str | None) -> None:
    """Fail fast on a HOST:PORT nothing listens on: Ray itself retries one for minutes."""
    if address is None or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--address takes 'auto' or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=10).close()
    except OSError as e:
        raise UserError(f"cannot reach the Ray cluster at {address}: {e.strerror or e}") from None


def connect(address: str | None) -> None:
    """Join the cluster at `address` ('auto': the one started here; None: RAY_ADDRESS, else that, else a new one)."""
    try:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, ValueError) as e:
        where = address or os.environ.get("RAY_ADDRESS") or "this machine"
        raise UserError(f"cannot connect to the Ray cluster at {where}: {e} "
                        "(a cluster with token authentication also needs RAY_AUTH_MODE=token here)") from None


def usable_nodes(num_cpus: float, num_gpus: float) -> list[str]:
    """The ids of the live nodes that have the resources of one group's task."""
    nodes = [n for n in ray.nodes() if n["Alive"]]
    fit = [n["NodeID"] for n in nodes
           if n["Resources"].get("CPU", 0) >= num_cpus and n["Resources"].get("GPU", 0) >= num_gpus]
    if not fit:
        have = ", ".join(f"{n['NodeManagerHostname']}: {n['Resources'].get('CPU', 0):g} CPUs "
                         f"{n['Resources'].get('GPU', 0):g} GPUs" for n in nodes)
        raise UserError(f"no node of the Ray cluster has {num_cpus:g} CPUs and {num_gpus:g} GPUs for a run group "
                        f"(--ray-cpus, --ray-gpus); its nodes have {have}")
    return fit


def check_shared(folder: Path, nodes: list[str]) -> None:
    """Make sure every node reads and writes `folder` as the driver sees it, before any training."""
    token = uuid.uuid4().hex
    driver_file = folder / f".ray-probe-{token}"
    driver_file.write_text(token)
    probes = []
    for k, node in enumerate(nodes):
        worker_file = folder / f".ray-probe-{token}-{k}"
        strategy = NodeAffinitySchedulingStrategy(node, soft=False)
        probes.append((worker_file, probe_task.options(scheduling_strategy=strategy).remote(
            str(driver_file), str(worker_file))))
    try:
        for worker_file, ref in probes:
            host, problem = ray.get(ref)
            if problem is None and not (worker_file.exists() and worker_file.read_text() == token):
                problem = "write files that the driver does not see"
            worker_file.unlink(missing_ok=True)
            if problem:
                raise UserError(f"Ray workers cannot write to the results path {folder}: on node {host} they "
                                f"{problem}; --out must be a filesystem that all nodes share, "
                                "mounted at the same path on each")
    finally:
        driver_file.unlink(missing_ok=True)
        for worker_file, _ in probes:
            worker_file.unlink(missing_ok=True)


def run_ray(groups: list[GroupSpec], address: str | None, console: Console, locked: list[Path],
            num_cpus: float = 1.0, num_gpus: float = 0.0) -> tuple[list[str], bool]:
    """Run every group as a Ray task; returns the errors and whether it was interrupted.

    Same contract as `harness.scheduler.run_local`: the first Ctrl-C (or SIGTERM) cancels the groups
    that have not started and asks the others to checkpoint at the end of their episode; those
    silent for STOP_GRACE_S after that, or all at a second one, are cancelled (they resume from
    their last checkpoint).
    """
    try:
        connect(address)
        nodes = usable_nodes(num_cpus, num_gpus)
        total = ray.cluster_resources()
        console.print(f"ray: {len(nodes)} node(s) fit a group ({num_cpus:g} CPU, {num_gpus:g} GPU each); "
                      f"{total.get('CPU', 0):g} CPUs, {total.get('GPU', 0):g} GPUs in the cluster", soft_wrap=True)
        # Workers have their own working folder: give them the results path as an absolute one.
        groups = [replace(g, root=Path(g.root).absolute()) for g in groups]
        for folder in sorted({g.root / g.suite for g in groups}):
            check_shared(folder, nodes)
        return supervise(groups, console, locked, num_cpus, num_gpus)
    finally:
        for run in locked:
            lock.release(run)
        ray.shutdown()


def supervise(groups: list[GroupSpec], console: Console, locked: list[Path],
              num_cpus: float, num_gpus: float) -> tuple[list[str], bool]:
    """Submit one task per group and show their progress until all have ended or Ctrl-C."""
    here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
    board = Board.options(scheduling_strategy=here).remote()
    threads = max(1, int(num_cpus))
    tasks = {train_task.options(num_cpus=num_cpus, num_gpus=num_gpus, name=f"harness {g.name}").remote(
        g, board, threads, workdir.searched()): g for g in groups}
    pending = list(tasks)
    started: set[str] = set()
    heard = {g.name: time.monotonic() for g in groups}  # when each group last sent word
    cancelled: list[GroupSpec] = []
    # Ctrl-C and SIGTERM are only noted here and acted on between two polls, so that one never
    # lands halfway through the bookkeeping below.
    stops: list[int] = []
    stopping: float | None = None  # when the groups were asked to stop
    previous = {sig: signal.signal(sig, lambda signum, _: stops.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Display(groups, console, locked) as display:
            while pending:
                finished, pending = ray.wait(pending, num_returns=len(pending), timeout=0.25)
                for p in ray.get(board.take.remote()):
                    started.add(p.group)
                    heard[p.group] = time.monotonic()
                    display.show(p)
                for ref in finished:
                    spec = tasks[ref]
                    try:
                        error = ray.get(ref)
                    except ray.exceptions.TaskCancelledError:
                        continue
                    except ray.exceptions.RayError as e:  # e.g. its worker or node lost once more than retried
                        error = f"{spec.name}: Ray task failed after up to {MAX_RETRIES} retries ({type(e).__name__})"
                        runner.mark_failed(spec, f"Ray task failed ({type(e).__name__}); --retry-failed resumes "
                                                    "from the last checkpoint")
                    if error:
                        display.fail(error)
                display.tick()
                if stops and stopping is None:
                    stopping = time.monotonic()
                    display.log(f"stopping: groups not started are cancelled, the others checkpoint at the end of "
                                f"their episode (one silent for {scheduler.STOP_GRACE_S:.0f} s is abandoned; Ctrl-C "
                                "again to abandon all now; an abandoned group resumes from its last checkpoint)")
                    ray.get(board.request_stop.remote())
                    for ref in pending:
                        if tasks[ref].name not in started:
                            ray.cancel(ref)
                            cancelled.append(tasks[ref])
                running = [ref for ref in pending if tasks[ref] not in cancelled]
                now = time.monotonic()
                if stopping is not None and running and (len(stops) > 1 or all(
                        now - max(stopping, heard[tasks[ref].name]) > scheduler.STOP_GRACE_S for ref in running)):
                    for ref in running:
                        display.log(f"{tasks[ref].name}: abandoned, still running {now - stopping:.0f} s after the "
                                    "stop request; its runs resume from their last checkpoint")
                        ray.cancel(ref, force=True)
                        cancelled.append(tasks[ref])
                    break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for spec in cancelled:
        for seed in spec.seeds:
            runstate.release(spec.run_dir(seed))
    return display.errors, stopping is not None
