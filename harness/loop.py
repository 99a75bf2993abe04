"""The training loop of one run group: S seeds of one (agent, task), stepped in lockstep.

Per environment step: act for every seed at once, step each seed's environment, add one
transition per seed to the replay, and make one batched update. Evaluations happen at fixed
step counts and checkpoints only between episodes, so a resumed run takes exactly the path of
an uninterrupted one. What the loop keeps beside its own state has an owner of its own:
evaluations `scoring`, the runs' files `runfiles`, checkpoints `groupstate`, policy files `policy`.
"""

import time
from collections.abc import Callable

import numpy as np
import torch

from agents.protocol import Agent
from harness import checkpoint, groupstate, policy, runstate, seeding
from harness import env as envs
from harness.config import config_hash
from harness.group import GroupSpec, Progress
from harness.malloc import keep_freed_memory
from harness.precision import autocast
from harness.replay import Replay
from harness.runfiles import RunFiles
from harness.scoring import Evaluations


class EpisodeStats:
    """Each seed's episode so far: return, length, start time, and sums of the updates' metrics."""

    def __init__(self, n: int, device: torch.device) -> None:
        self.n, self.device = n, device
        self.ret, self.length = np.zeros(n), np.zeros(n, dtype=np.int64)
        self.start = np.full(n, time.perf_counter())
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, torch.Tensor] = {}

    def begin(self, k: int) -> None:
        self.ret[k], self.length[k], self.start[k] = 0.0, 0, time.perf_counter()
        for key in self.sums:
            self.sums[key][k], self.counts[key][k] = 0.0, 0.0

    def stepped(self, reward: np.ndarray, steps: np.ndarray) -> None:
        """Each seed's reward and control steps of one step of the loop (fewer than `action_repeat`
        where its episode ended within them)."""
        self.ret += reward
        self.length += steps

    def add(self, metrics: dict[str, torch.Tensor]) -> None:
        """One update's metrics, `[S]` each; a metric some updates leave out (TD3's delayed actor
        loss) is the mean over the updates that give it."""
        for key, value in metrics.items():
            if key not in self.sums:
                self.sums[key] = torch.zeros(self.n, device=self.device)
                self.counts[key] = torch.zeros(self.n, device=self.device)
            self.sums[key] += value.float()
            self.counts[key] += 1

    def means(self) -> dict[str, torch.Tensor]:
        return {key: self.sums[key] / self.counts[key].clamp(min=1) for key in self.sums}

    def row(self, k: int, means: dict[str, torch.Tensor], column: Callable[[str], str]) -> dict:
        """Seed k's episode as train.parquet keeps it, each metric in its `column`; a metric without
        updates in it is left out."""
        row = {"return": float(self.ret[k]), "length": int(self.length[k]),
               "steps_per_s": float(self.length[k] / max(time.perf_counter() - self.start[k], 1e-9))}
        for key in self.sums:
            if self.counts[key][k] > 0:
                row[column(key)] = float(means[key][k])
        return row


class RunGroup:
    """A group's training: its environments, agent, replay and exploration streams, the step, each
    seed's episodes and the seeds that failed, and one pass of the loop after another."""

    def __init__(self, spec: GroupSpec, report: Callable[[Progress], None]) -> None:
        keep_freed_memory()
        self.spec, self.report, self.cfg = spec, report, spec.config
        cfg, seeds = self.cfg, spec.seeds
        self.n = len(seeds)
        self.device = torch.device(spec.device)
        self.envs = [envs.make(spec.task, s, "train_env", cfg["episode_steps"], cfg["action_repeat"]) for s in seeds]
        self.evaluations = Evaluations(spec, self.device)
        self.obs_dim, self.act_dim = self.envs[0].obs_dim, self.envs[0].act_dim
        self.agent: Agent = spec.agent_spec.cls(*seeding.agent_streams(seeds, self.device), self.obs_dim,
                                                self.act_dim, cfg, self.device)
        capacity = min(cfg["replay_size"], cfg["steps"] // cfg["action_repeat"])
        self.cuts = self.envs[0].ends_early and self.n > 1
        every = (cfg["checkpoint_every"] or cfg["eval_every"]) // cfg["action_repeat"]
        self.replay = Replay(seeding.generators(seeds, "replay", self.device), capacity, self.obs_dim,
                             self.act_dim, self.device, cfg["episode_steps"] // cfg["action_repeat"],
                             max(every, 1) if self.cuts else None)
        self.explore_gens = seeding.generators(seeds, "explore")
        self.cast = autocast(cfg, self.device)
        self.hash = config_hash(cfg)
        self.files = RunFiles(spec, self.hash, self.obs_dim, self.act_dim, self.evaluations.protocol(),
                              self.envs[0].return_scale())
        self.step = 0
        self.episodes = [0] * self.n
        self.failed: dict[int, dict] = {}  # lane -> {"step", "reason"}
        self.elapsed = 0.0
        self.t0 = time.perf_counter()
        # Between steps of the loop: each seed's observation, whether its episode has ended, and the
        # episode so far. A checkpoint is taken where every episode has ended, so it needs none of them.
        self.obs = np.zeros((self.n, self.obs_dim), dtype=np.float32)
        self.ended = np.ones(self.n, dtype=bool)
        self.stats = EpisodeStats(self.n, self.device)
        self.last_eval: float | None = None
        self.last_report = (self.t0, self.step)  # (time, step) of the last progress report
        self.rate: float | None = None  # steps/s there, which every event also says
        self.next_checkpoint = self.checkpoint_step()

    def train_loop(self, should_stop: Callable[[], bool]) -> bool:
        """Train to the configured step count; returns False when stopped early (checkpointed).

        Each pass starts between steps, where a checkpoint can be due, then steps every seed once
        (collect, learn, close the episodes that ended) and evaluates where that step is due."""
        self.next_checkpoint = self.checkpoint_step()
        self.last_report = (time.perf_counter(), self.step)
        self.evaluate_if_due()
        while self.step < self.cfg["steps"]:
            if self.checkpoint_if_due(should_stop) and should_stop():
                return False
            self.collect()
            if self.step > self.cfg["init_steps"]:
                self.learn()
            if self.ended.any():
                self.close_episodes()
            self.report_progress()
            self.evaluate_if_due()
        return True

    def checkpoint_if_due(self, should_stop: Callable[[], bool]) -> bool:
        """Checkpoint every `checkpoint_every` steps (0: at each evaluation's) and where asked to
        stop, but only where every seed is between episodes: an environment then holds nothing but
        its random generator, so a resume replays the same episodes. Returns whether it did."""
        if not (self.ended.all() and self.step > 0 and (self.step >= self.next_checkpoint or should_stop())):
            return False
        groupstate.save(self)
        self.files.persist(self.step, self.failed, runstate.progress)
        self.next_checkpoint = self.checkpoint_step()
        return True

    def checkpoint_step(self) -> int:
        """The step of the next regular checkpoint: the next multiple of `checkpoint_every` (0: of `eval_every`)."""
        every = self.cfg["checkpoint_every"] or self.cfg["eval_every"]
        return (self.step // every + 1) * every

    def collect(self) -> None:
        """Start the episodes that ended, act for every seed at once, step each seed's environment
        and add the transitions to the replay.

        A checkpoint waits until every seed is between episodes. Where the task's episodes end early
        (`Env.ends_early`), seeds end them at different steps: once a checkpoint is due, the first
        step where some seed's episode ends truncates the others' (as a time limit does: their
        targets bootstrap), so that a checkpoint comes at most an episode after it is due."""
        n, repeat = self.n, self.cfg["action_repeat"]
        for k in np.flatnonzero(self.ended):
            self.obs[k] = self.envs[k].reset()
            self.stats.begin(k)
        self.ended[:] = False
        before = np.array([env.t for env in self.envs])
        obs_t = torch.as_tensor(self.obs, device=self.device)
        action = self.explore(obs_t)
        action_np = action.numpy().astype(np.float64)
        for k in np.flatnonzero(~np.isfinite(action_np).all(1)):
            self.fail(int(k), "actions")
        next_obs = self.obs.copy()
        reward, not_done = np.zeros(n, dtype=np.float32), np.ones(n, dtype=np.float32)
        for k, env in enumerate(self.envs):
            if k in self.failed:  # a diverged seed only keeps its place in the lockstep
                self.ended[k] = env.idle()
                continue
            st = env.step(action_np[k])
            next_obs[k], reward[k] = st.obs, st.reward
            not_done[k] = 0.0 if st.terminal else 1.0
            self.ended[k] = st.last
        if self.cuts and self.ended.any() and self.step + repeat >= self.next_checkpoint:
            self.ended[:] = True
        self.replay.add(obs=obs_t, action=action.to(self.device), reward=torch.as_tensor(reward, device=self.device),
                        next_obs=torch.as_tensor(next_obs, device=self.device),
                        not_done=torch.as_tensor(not_done, device=self.device),
                        last=torch.as_tensor(self.ended, device=self.device))
        self.obs = next_obs
        self.stats.stepped(reward, np.array([env.t for env in self.envs]) - before)
        self.step += repeat

    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        """Uniform random actions for the first `init_steps`, then the exploring policy's; `[S, A]` on the CPU."""
        if self.step < self.cfg["init_steps"]:
            return torch.stack([torch.rand(self.act_dim, generator=g) * 2 - 1 for g in self.explore_gens])
        with self.cast:
            return self.agent.act(obs, explore=True).float().cpu()

    def learn(self) -> None:
        """`updates_per_step` updates, each on a fresh minibatch per seed; their metrics join the episodes' means."""
        for _ in range(self.cfg["updates_per_step"]):
            with self.cast:
                metrics = self.agent.update(self.replay.sample(self.cfg["batch_size"]))
            self.stats.add(metrics)

    def close_episodes(self) -> None:
        """Fail the seeds that diverged, then keep a train.parquet row per live seed whose episode ended."""
        means = self.stats.means()
        self.check_divergence(means)
        spec = self.spec
        for k in np.flatnonzero(self.ended):
            if k in self.failed:
                continue
            self.files.rows["train"][k].append({
                "agent": spec.agent, "task": spec.task, "seed": spec.seeds[k], "step": self.step,
                "episode": self.episodes[k], **self.stats.row(k, means, self.files.column),
                "wall_time_s": self.wall_time()})
            self.episodes[k] += 1

    def check_divergence(self, metrics: dict[str, torch.Tensor]) -> None:
        """Fail every seed whose episode-mean metrics or weights (as the agent tells) are not finite."""
        finite = self.agent.finite().cpu()
        for value in metrics.values():
            finite &= torch.isfinite(value).cpu()
        for k in torch.nonzero(~finite).flatten().tolist():
            bad = [name for name, v in metrics.items() if not torch.isfinite(v[k])]
            self.fail(k, ", ".join(bad) if bad else "weights")

    def fail(self, lane: int, what: str) -> None:
        """Mark a seed diverged: it is dropped from storage and its environment is not stepped.

        Lanes never mix (every operation is per lane), so a diverged seed cannot spoil the
        others of its group, which carry on.
        """
        if lane in self.failed:
            return
        reason = f"diverged at step {self.step}: non-finite {what}"
        self.failed[lane] = {"step": self.step, "reason": reason}
        self.event(f"seed {self.spec.seeds[lane]} {reason}")

    def evaluate_if_due(self) -> None:
        """Evaluate where `Evaluations.due` says, recording where it says (`Evaluations.records`)."""
        if not self.evaluations.due(self.step, self.files.rows["evals"]):
            return
        self.last_eval = self.evaluations.run(self.agent, self.cast, self.step, self.failed, self.files.rows,
                                              self.wall_time, self.event)
        self.report(Progress(self.spec.name, self.step, self.cfg["steps"], self.rate, self.last_eval,
                             event=f"eval at {self.step}: {self.last_eval:.1f}"))

    def report_progress(self) -> None:
        """Steps/s and the last evaluation, about once a second."""
        now = time.perf_counter()
        since, step = self.last_report
        if now - since > 1.0:
            self.rate = (self.step - step) / (now - since)
            self.report(Progress(self.spec.name, self.step, self.cfg["steps"], self.rate, self.last_eval))
            self.last_report = (now, self.step)

    def event(self, text: str) -> None:
        """Tell the scheduler what happened at this step."""
        self.report(Progress(self.spec.name, self.step, self.cfg["steps"], self.rate, event=text))

    def wall_time(self) -> float:
        """Seconds of training, over every (re)start."""
        return self.elapsed + time.perf_counter() - self.t0


def train_group(spec: GroupSpec, report: Callable[[Progress], None],
                should_stop: Callable[[], bool] = lambda: False) -> bool:
    """Train (or resume) one run group; returns False if it stopped early at `should_stop`."""
    group = RunGroup(spec, report)
    try:
        resumed = groupstate.load(group)
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError) as e:
        # The checksum held, but the content is not this group's state: skip it, as a corrupt one.
        report(Progress(spec.name, 0, spec.config["steps"], None, event=f"warning: checkpoint "
                        f"{spec.checkpoint_path} does not hold this group's state ({type(e).__name__}: {e}); "
                        "ignoring it and starting from step 0"))
        group, resumed = RunGroup(spec, report), False
    if resumed:
        report(Progress(spec.name, group.step, spec.config["steps"], group.rate, event=f"resumed at step {group.step}"))
    group.files.write_configs(group.step)
    for seed in spec.seeds:
        runstate.start(spec.run_dir(seed), group.step)
    if not group.train_loop(should_stop):
        group.files.persist(group.step, group.failed, runstate.stop)
        report(Progress(spec.name, group.step, spec.config["steps"], group.rate, event=f"stopped at step {group.step}"))
        return False
    group.files.persist(group.step, group.failed, runstate.finish)
    policy.save_group(spec, group.agent, group.step, group.failed)
    checkpoint.remove(spec.checkpoint_path)
    report(Progress(spec.name, group.step, spec.config["steps"], group.rate, event="done"))
    return True
