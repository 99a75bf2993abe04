"""The training loop of one run group: S seeds of one (agent, task), stepped in lockstep.

Per environment step: act for every seed at once, step each seed's environment, add one
transition per seed to the replay, and make one batched update. Evaluations happen at fixed
step counts and checkpoints only between episodes, so a resumed run takes exactly the path of
an uninterrupted one.
"""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from agents import AgentSpec
from agents.protocol import Agent, SoftCritic
from harness import checkpoint, policy, registry, runstate, seeding, store
from harness.precision import autocast
from harness.config import config_hash
from harness.errors import UserError
from harness.env import Env
from harness.malloc import keep_freed_memory
from harness.replay import Replay

# Raised whenever what a checkpoint holds changes; a checkpoint of another format is skipped, never misread.
CHECKPOINT_FORMAT = 4


@dataclass
class GroupSpec:
    suite: str
    agent: str
    task: str
    seeds: list[int]
    config: dict
    root: Path
    device: str = "cpu"
    base: str = ""  # the agent a suite's variant is ("": `agent` itself)
    overrides: dict = field(default_factory=dict)  # the variant's own settings

    @property
    def agent_spec(self) -> AgentSpec:
        return registry.lookup(self.base or self.agent)

    @property
    def name(self) -> str:
        return f"{self.agent}/{self.task}"

    def run_dir(self, seed: int) -> Path:
        return store.run_dir(self.root, self.suite, self.agent, self.task, seed)

    @property
    def checkpoint_path(self) -> Path:
        return store.checkpoint_dir(self.root, self.suite, self.agent, self.task, self.seeds)


@dataclass
class Progress:
    """What the loop tells the scheduler, about once a second and at every event."""

    group: str
    step: int
    total: int
    steps_per_s: float
    last_eval: float | None = None
    event: str | None = None


def evaluate(agent: Agent, envs: list[Env], episodes: int, gamma: float, cast, captures: dict | None = None) -> np.ndarray:
    """`[S, episodes, 3]`: return, discounted return and the critic's Q at the first state.

    `captures` (lane -> `record.Capture`) record that lane's first episode while it is scored, so
    a recording is one of the evaluation's own episodes.
    """
    s = len(envs)
    out = np.zeros((s, episodes, 3))
    for ep in range(episodes):
        obs = np.stack([env.reset() for env in envs])
        recording = (captures or {}) if ep == 0 else {}
        for capture in recording.values():
            capture.begin()
        done = np.zeros(s, dtype=bool)
        discount = 1.0
        with cast:
            first = torch.as_tensor(obs, device=agent.device)
            out[:, ep, 2] = agent.q_value(first, agent.act(first, explore=False)).float().cpu().numpy()
        while not done.all():
            with cast:
                obs_t = torch.as_tensor(obs, device=agent.device)
                action_t = agent.act(obs_t, explore=False)
                if recording:
                    from harness.record import explain
                    series = explain(agent, obs_t, action_t)
            action = action_t.float().cpu().numpy()
            for k, env in enumerate(envs):
                if done[k]:
                    continue
                # A diverged seed's NaN actions are replaced so its environment can finish.
                act = np.nan_to_num(action[k]).clip(-1, 1)
                if k in recording:
                    recording[k].act(act, {name: values[k] for name, values in series.items()})
                st = env.step(act)
                if k in recording:
                    recording[k].stepped(st.reward)
                out[k, ep, 0] += st.reward
                out[k, ep, 1] += discount * st.reward
                obs[k], done[k] = st.obs, st.last
            discount *= gamma
    return out


def evaluations_before(cfg: dict, step: int) -> int:
    """How many evaluations a run of `cfg` made before the one at `step`: `evaluate_if_due`'s, at
    each multiple of `eval_every` (one of `action_repeat`, which the config checks) below `steps`,
    then one at the end."""
    return len(range(0, min(step, cfg["steps"]), cfg["eval_every"]))


def soft_return(rewards: np.ndarray, log_probs: np.ndarray, alpha: float, gamma: float) -> float:
    """What a soft critic's Q(s0, a0) estimates, measured on one episode of its policy:
    sum_t gamma^t r_t - alpha * sum_{t>=1} gamma^t log pi(a_t|s_t).

    The entropy bonus starts at t = 1: Q(s0, a0) is the value of a0 already taken. `log_probs[t]`
    is the log-probability of the action taken at step t.
    """
    discounts = gamma ** np.arange(len(rewards))
    return float(discounts @ rewards - alpha * (discounts[1:] @ log_probs[1:]))


def measure_soft_values(agent: SoftCritic, envs: list[Env], noise: list[torch.Generator], episodes: int,
                        gamma: float, cast) -> np.ndarray:
    """`[S, episodes, 5]` for a soft critic: Q(s0, a0) at a sampled a0, the soft return, the return,
    the discounted return and alpha, from episodes of the stochastic policy that critic evaluates,
    its noise from `noise` (the value_noise stream), so that training draws what it would without them."""
    s = len(envs)
    out = np.zeros((s, episodes, 5))
    alpha = agent.temperature().float().cpu().numpy()
    for ep in range(episodes):
        obs = np.stack([env.reset() for env in envs])
        rewards, log_probs = [[] for _ in envs], [[] for _ in envs]
        done = np.zeros(s, dtype=bool)
        first = True
        while not done.all():
            with cast:
                obs_t = torch.as_tensor(obs, device=agent.device)
                action_t, log_prob_t = agent.sample_with_log_prob(obs_t, noise)
                if first:
                    out[:, ep, 0] = agent.q_value(obs_t, action_t).float().cpu().numpy()
                    first = False
            action, log_prob = action_t.float().cpu().numpy(), log_prob_t.float().cpu().numpy()
            for k, env in enumerate(envs):
                if done[k]:
                    continue
                st = env.step(np.nan_to_num(action[k]).clip(-1, 1))
                rewards[k].append(st.reward)
                log_probs[k].append(log_prob[k])
                obs[k], done[k] = st.obs, st.last
        for k in range(s):
            r, lp = np.asarray(rewards[k]), np.asarray(log_probs[k])
            out[k, ep, 1] = soft_return(r, lp, float(alpha[k]), gamma)
            out[k, ep, 2] = r.sum()
            out[k, ep, 3] = soft_return(r, lp, 0.0, gamma)  # at alpha 0: the plain discounted return
            out[k, ep, 4] = alpha[k]
    return out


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

    def stepped(self, reward: np.ndarray, repeat: int) -> None:
        self.ret += reward
        self.length += repeat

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

    def row(self, k: int, means: dict[str, torch.Tensor]) -> dict:
        """Seed k's episode as train.parquet keeps it; a metric without updates in it is left out."""
        row = {"return": float(self.ret[k]), "length": int(self.length[k]),
               "steps_per_s": float(self.length[k] / max(time.perf_counter() - self.start[k], 1e-9))}
        for key in self.sums:
            if self.counts[key][k] > 0:
                row[key] = float(means[key][k])
        return row


def check_rows(rows: object, kind: str, spec: GroupSpec, seed: int, step: int) -> None:
    """Raise a ValueError where a checkpoint's `kind` rows (evals, train, values) of one seed are not
    that run's rows at steps 0..`step` in order, or differ from those its parquet file holds up to `step`."""
    schema, where = store.SCHEMAS[kind], f"{kind} of seed {seed}"
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ValueError(f"{where} must be a list of rows")
    try:
        frame = pa.Table.from_pylist([{f.name: r.get(f.name) for f in schema} for r in rows], schema=schema).to_pandas()
    except pa.ArrowException as e:
        raise ValueError(f"{where}: {str(e).splitlines()[0]}") from None
    if not ((frame["agent"] == spec.agent) & (frame["task"] == spec.task) & (frame["seed"] == seed)).all():
        raise ValueError(f"{where} hold a row of another run")
    if not (frame["step"].between(0, step).all() and frame["step"].is_monotonic_increasing):
        raise ValueError(f"{where} are not in order of steps up to {step}")
    path = spec.run_dir(seed) / f"{kind}.parquet"
    if not path.exists():
        return
    try:
        stored = store.read_rows(path, schema)
    except ValueError:
        return  # the resume writes it anew from the checkpoint
    stored = stored[stored["step"] <= step].reset_index(drop=True)
    if not stored.equals(frame.iloc[:len(stored)].reset_index(drop=True)):
        raise ValueError(f"{where} disagree with {path.name}")


class RunGroup:
    """The state of a training run group, with everything a checkpoint needs in one place."""

    def __init__(self, spec: GroupSpec, report: Callable[[Progress], None]) -> None:
        keep_freed_memory()
        self.spec, self.report, self.cfg = spec, report, spec.config
        cfg, seeds = self.cfg, spec.seeds
        self.n = len(seeds)
        self.device = torch.device(spec.device)
        self.envs = [Env(spec.task, seeding.env_random(s, "train_env"), cfg["episode_steps"], cfg["action_repeat"])
                     for s in seeds]
        self.eval_envs = [Env(spec.task, seeding.env_random(s, "eval_env"), cfg["episode_steps"], cfg["action_repeat"])
                          for s in seeds]
        agent_cls = spec.agent_spec.cls
        # The policy a soft critic evaluates plays on envs and noise of its own, so the evaluation's
        # episodes and training's random draws stay as they are without it.
        soft = agent_cls.soft_value and cfg["value_episodes"] > 0
        self.value_envs = [Env(spec.task, seeding.env_random(s, "value_env"), cfg["episode_steps"],
                               cfg["action_repeat"]) for s in seeds] if soft else []
        self.value_noise = seeding.generators(seeds, "value_noise", self.device) if soft else []
        self.obs_dim, self.act_dim = self.envs[0].obs_dim, self.envs[0].act_dim
        self.agent: Agent = agent_cls(*seeding.agent_streams(seeds, self.device), self.obs_dim, self.act_dim, cfg,
                                      self.device)
        capacity = min(cfg["replay_size"], cfg["steps"] // cfg["action_repeat"])
        self.replay = Replay(seeding.generators(seeds, "replay", self.device), capacity, self.obs_dim,
                             self.act_dim, self.device, cfg["episode_steps"] // cfg["action_repeat"])
        self.explore_gens = seeding.generators(seeds, "explore")
        self.cast = autocast(cfg, self.device)
        self.hash = config_hash(cfg)
        self.step = 0
        self.episodes = [0] * self.n
        self.evals: list[list[dict]] = [[] for _ in seeds]
        self.train: list[list[dict]] = [[] for _ in seeds]
        self.values: list[list[dict]] = [[] for _ in seeds]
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

    # -- checkpoints -------------------------------------------------------------------------

    def save_checkpoint(self) -> None:
        checkpoint.save(self.spec.checkpoint_path, {
            "format": CHECKPOINT_FORMAT, "config_hash": self.hash, "step": self.step, "episodes": self.episodes,
            "elapsed": self.wall_time(), "failed": self.failed,
            "agent": checkpoint.capture(self.agent.parts()), "replay": self.replay.state(),
            "explore_gens": [g.get_state() for g in self.explore_gens],
            "env_rng": [env.rng_state() for env in self.envs],
            "eval_env_rng": [env.rng_state() for env in self.eval_envs],
            "value_env_rng": [env.rng_state() for env in self.value_envs],
            "value_noise": [g.get_state() for g in self.value_noise],
            "evals": self.evals, "train": self.train, "values": self.values,
        }, self.replay.arrays())

    def load_checkpoint(self) -> bool:
        """Take the state of the group's checkpoint, where it has one of this configuration (of another,
        it says so and starts afresh); a ValueError, or another error `train_group` catches, where
        the checkpoint's content disagrees with the group (`check_saved`, and the shapes restoring checks)."""
        found = checkpoint.load(self.spec.checkpoint_path)
        if found is None:
            return False
        saved, arrays = found
        if not isinstance(saved, dict):
            raise ValueError(f"its state is a {type(saved).__name__}, not a dict")
        if saved.get("config_hash") != self.hash:
            self.report(Progress(self.spec.name, 0, self.cfg["steps"], 0.0, event=f"warning: checkpoint "
                                 f"{self.spec.checkpoint_path} is of another configuration than this group's; "
                                 "ignoring it and starting from step 0"))
            return False
        if saved.get("format") != CHECKPOINT_FORMAT:
            raise UserError(f"{self.spec.checkpoint_path} was written by an older harness (checkpoint format "
                            f"{saved.get('format', 1)}, this one reads {CHECKPOINT_FORMAT}); resume it with the commit "
                            "named in its runs' config.json, or use --force to start over")
        self.check_saved(saved)
        checkpoint.restore(self.agent.parts(), saved["agent"])
        self.replay.load(saved["replay"], arrays)
        for g, s in zip(self.explore_gens, saved["explore_gens"]):
            g.set_state(s)
        for env, s in zip(self.envs, saved["env_rng"]):
            env.set_rng_state(s)
        for env, s in zip(self.eval_envs, saved["eval_env_rng"]):
            env.set_rng_state(s)
        for env, s in zip(self.value_envs, saved["value_env_rng"]):
            env.set_rng_state(s)
        for g, s in zip(self.value_noise, saved["value_noise"]):
            g.set_state(s)
        self.step, self.episodes, self.elapsed = saved["step"], saved["episodes"], saved["elapsed"]
        self.evals, self.train, self.failed = saved["evals"], saved["train"], saved["failed"]
        self.values = saved["values"]
        return True

    def check_saved(self, saved: dict) -> None:
        """Raise a ValueError saying where a checkpoint's plain data disagrees with this group: a step
        outside 0..steps, or other than where every live seed's last training episode ended; per-seed
        state for another number of seeds; rows of another run, out of order, or other than its runs'
        parquet files hold up to that step (those files lag the checkpoint at most, never differ)."""
        n, steps, step = self.n, self.cfg["steps"], saved.get("step")
        if not store.whole(step) or step > steps:
            raise ValueError(f"step {step!r} is outside 0..{steps}")
        per_seed = {"episodes": n, "evals": n, "train": n, "values": n, "explore_gens": n, "env_rng": n,
                    "eval_env_rng": n, "value_env_rng": len(self.value_envs), "value_noise": len(self.value_noise)}
        for key, length in per_seed.items():
            if not isinstance(saved.get(key), list) or len(saved[key]) != length:
                raise ValueError(f"{key} must be a list of {length}, one per seed")
        elapsed, failed = saved.get("elapsed"), saved.get("failed")
        if not isinstance(elapsed, (int, float)) or isinstance(elapsed, bool) or not 0 <= elapsed < math.inf:
            raise ValueError(f"elapsed must be a number of seconds, got {elapsed!r}")
        if not isinstance(failed, dict) or not all(
                store.whole(lane) and lane < n and isinstance(f, dict) and store.whole(f.get("step"))
                and f["step"] <= step and isinstance(f.get("reason"), str) for lane, f in failed.items()):
            raise ValueError(f"failed must map seed lanes 0..{n - 1} to a step up to {step} and a reason")
        for lane, seed in enumerate(self.spec.seeds):
            for kind in store.SCHEMAS:
                check_rows(saved[kind][lane], kind, self.spec, seed, step)
            train, episodes = saved["train"][lane], saved["episodes"][lane]
            ended = train[-1]["step"] if train else 0
            if lane not in failed and ended != step:
                raise ValueError(f"step {step} is not where the last training episode of seed {seed} ended, {ended}")
            if episodes != len(train):
                raise ValueError(f"episodes of seed {seed}, {episodes!r}, is not its {len(train)} training episodes")

    # -- storage -----------------------------------------------------------------------------

    def wall_time(self) -> float:
        return self.elapsed + time.perf_counter() - self.t0

    def write_configs(self) -> None:
        """config.json per seed; `starts` keeps every (re)start's step, commit and machine, so a run
        that was resumed elsewhere or on newer code says so."""
        spec, cfg = self.spec, self.cfg
        start = {"step": self.step, "time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "git_commit": store.git_commit(), "machine": store.machine(),
                 "torch_threads": torch.get_num_threads()}
        for seed in spec.seeds:
            path = spec.run_dir(seed) / "config.json"
            starts = (store.read_config(path.parent) or {}).get("starts", []) if self.step else []
            store.write_json(path, {
                "suite": spec.suite, "agent": spec.agent, "base_agent": spec.base or spec.agent,
                "overrides": spec.overrides, "task": spec.task, "seed": seed,
                "group_seeds": spec.seeds, "config": cfg, "config_hash": self.hash,
                # What a report needs of the agent and the task, so that it needs neither's code.
                "soft_critic": bool(spec.agent_spec.cls.soft_value), "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "versions": store.versions(), "git_commit": start["git_commit"], "device": spec.device,
                "protocol": {
                    "eval_episodes": cfg["eval_episodes"], "eval_every": cfg["eval_every"],
                    "eval_action": "deterministic (tanh of the mean for SAC, no noise for TD3/DDPG)",
                    "random_streams": f"{seeding.SCHEME}: SeedSequence(seed, spawn_key=(purpose,)) for purposes "
                                      f"{', '.join(seeding.PURPOSES)}",
                    "steps": "environment control steps",
                    "time_limit": "truncation, bootstrapped",
                    "value_episodes": self.value_protocol(),
                },
                "starts": [*starts, start],
            })

    def value_protocol(self) -> str:
        if not self.value_envs:
            return "none: the critic's value is the deterministic policy's discounted return (evals.parquet)"
        return (f"{self.cfg['value_episodes']} episodes of the stochastic policy per evaluation, on the value_env "
                "and value_noise streams: the soft critic's Q(s0, a0) against their Monte Carlo soft return (values.parquet)")

    def persist(self, transition: Callable[[Path, int, float | None], None]) -> None:
        """Write every seed's parquet files, then its status by `transition` (runstate's `progress`,
        `stop` or `finish`); a failed seed keeps its failure."""
        for k, seed in enumerate(self.spec.seeds):
            run = self.spec.run_dir(seed)
            store.write_rows(run / "evals.parquet", self.evals[k], store.EVAL_SCHEMA)
            store.write_rows(run / "train.parquet", self.train[k], store.TRAIN_SCHEMA)
            store.write_rows(run / "values.parquet", self.values[k], store.VALUE_SCHEMA)
            last = [r["return"] for r in self.evals[k] if r["step"] == self.evals[k][-1]["step"]] if self.evals[k] else []
            last_eval = float(np.mean(last)) if last else None
            if k in self.failed:
                runstate.fail(run, self.failed[k]["step"], self.failed[k]["reason"], last_eval)
            else:
                transition(run, self.step, last_eval)

    # -- training ----------------------------------------------------------------------------

    def run_eval(self, record: bool) -> float:
        cfg = self.cfg
        captures = self.start_recordings() if record else {}
        result = evaluate(self.agent, self.eval_envs, cfg["eval_episodes"], cfg["gamma"], self.cast, captures)
        now = self.wall_time()
        for k, seed in enumerate(self.spec.seeds):
            if k in self.failed:
                continue
            for ep in range(cfg["eval_episodes"]):
                self.evals[k].append({
                    "agent": self.spec.agent, "task": self.spec.task, "seed": seed, "step": self.step,
                    "episode": ep, "return": float(result[k, ep, 0]),
                    "discounted_return": float(result[k, ep, 1]), "q_initial": float(result[k, ep, 2]),
                    "wall_time_s": now,
                })
        self.write_recordings(captures, result)
        if self.value_envs:
            values = measure_soft_values(self.agent, self.value_envs, self.value_noise, cfg["value_episodes"],
                                         cfg["gamma"], self.cast)
            for k, seed in enumerate(self.spec.seeds):
                if k in self.failed:
                    continue
                for ep in range(cfg["value_episodes"]):
                    q, soft, ret, disc, alpha = map(float, values[k, ep])
                    self.values[k].append({
                        "agent": self.spec.agent, "task": self.spec.task, "seed": seed, "step": self.step,
                        "episode": ep, "q_initial": q, "soft_return": soft, "return": ret,
                        "discounted_return": disc, "alpha": alpha, "wall_time_s": now,
                    })
        alive = [k for k in range(self.n) if k not in self.failed]
        return float(result[alive, :, 0].mean()) if alive else float("nan")

    def fail(self, lane: int, what: str) -> None:
        """Mark a seed diverged: it is dropped from storage and its environment is not stepped.

        Lanes never mix (every operation is per lane), so a diverged seed cannot spoil the
        others of its group, which carry on.
        """
        if lane in self.failed:
            return
        reason = f"diverged at step {self.step}: non-finite {what}"
        self.failed[lane] = {"step": self.step, "reason": reason}
        self.report(Progress(self.spec.name, self.step, self.cfg["steps"], 0.0,
                             event=f"seed {self.spec.seeds[lane]} {reason}"))

    def check_divergence(self, metrics: dict[str, torch.Tensor]) -> None:
        """Fail every seed whose episode-mean metrics or weights (as the agent tells) are not finite."""
        finite = self.agent.finite().cpu()
        for value in metrics.values():
            finite &= torch.isfinite(value).cpu()
        for k in torch.nonzero(~finite).flatten().tolist():
            bad = [name for name, v in metrics.items() if not torch.isfinite(v[k])]
            self.fail(k, ", ".join(bad) if bad else "weights")

    def train_loop(self, should_stop: Callable[[], bool]) -> bool:
        """Train to the configured step count; returns False when stopped early (checkpointed)."""
        cfg = self.cfg
        ckpt_every = cfg["checkpoint_every"] or cfg["eval_every"]
        next_ckpt = (self.step // ckpt_every + 1) * ckpt_every
        self.last_report = (time.perf_counter(), self.step)
        while True:
            self.evaluate_if_due()
            if self.step >= cfg["steps"]:
                return True
            # Checkpoint only where every seed is between episodes: an environment then holds
            # nothing but its random generator, so a resume replays the same episodes.
            if self.ended.all() and self.step > 0 and (self.step >= next_ckpt or should_stop()):
                self.save_checkpoint()
                self.persist(runstate.progress)
                next_ckpt = (self.step // ckpt_every + 1) * ckpt_every
                if should_stop():
                    return False
            self.collect()
            if self.step > cfg["init_steps"]:
                self.learn()
            if self.ended.any():
                self.close_episodes()
            self.report_progress()

    def evaluate_if_due(self) -> None:
        """Evaluate every `eval_every` steps and at the end, once per step: a resumed group may have
        evaluated at its step already. Recordings at the end and at every `record_every`-th one."""
        cfg, step = self.cfg, self.step
        due = step % cfg["eval_every"] == 0 or step >= cfg["steps"]
        if not due or any(ev and ev[-1]["step"] == step for ev in self.evals):
            return
        nth = step // cfg["eval_every"]
        record = cfg["record"] and (step >= cfg["steps"] or (cfg["record_every"] and nth % cfg["record_every"] == 0))
        self.last_eval = self.run_eval(record)
        self.report(Progress(self.spec.name, step, cfg["steps"], 0.0, self.last_eval,
                             event=f"eval at {step}: {self.last_eval:.1f}"))

    def collect(self) -> None:
        """Start the episodes that ended, act for every seed at once, step each seed's environment
        and add the transitions to the replay."""
        n, repeat = self.n, self.cfg["action_repeat"]
        for k in np.flatnonzero(self.ended):
            self.obs[k] = self.envs[k].reset()
            self.stats.begin(k)
        self.ended[:] = False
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
        self.replay.add(obs=obs_t, action=action.to(self.device), reward=torch.as_tensor(reward, device=self.device),
                        next_obs=torch.as_tensor(next_obs, device=self.device),
                        not_done=torch.as_tensor(not_done, device=self.device),
                        last=torch.as_tensor(self.ended, device=self.device))
        self.obs = next_obs
        self.stats.stepped(reward, repeat)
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
            self.train[k].append({"agent": spec.agent, "task": spec.task, "seed": spec.seeds[k], "step": self.step,
                                  "episode": self.episodes[k], **self.stats.row(k, means),
                                  "wall_time_s": self.wall_time()})
            self.episodes[k] += 1

    def report_progress(self) -> None:
        """Steps/s and the last evaluation, about once a second."""
        now = time.perf_counter()
        since, step = self.last_report
        if now - since > 1.0:
            self.report(Progress(self.spec.name, self.step, self.cfg["steps"], (self.step - step) / (now - since),
                                 self.last_eval))
            self.last_report = (now, self.step)

    def start_recordings(self) -> dict:
        """A `record.Capture` per live seed, for the first episode of the evaluation about to run.

        A recording that fails is reported and skipped: it must never cost the results.
        """
        from harness import record

        try:
            camera = record.camera_available(self.eval_envs[0])
            stride = self.cfg["episode_steps"] + 1
            return {k: record.Capture(env, self.spec.agent, stride, camera)
                    for k, env in enumerate(self.eval_envs) if k not in self.failed}
        except Exception as e:
            self.report(Progress(self.spec.name, self.step, self.cfg["steps"], 0.0, event=f"recording failed: {e}"))
            return {}

    def write_recordings(self, captures: dict, result: np.ndarray) -> None:
        """Each seed's captured episode to <run>/rollouts/step_<N>.rrd, saying which scored episode it is."""
        from harness import record

        spec = self.spec
        for k, capture in captures.items():
            if k in self.failed:
                continue
            seed, began = spec.seeds[k], time.perf_counter()
            path = store.rollout_path(spec.run_dir(seed), self.step)
            capture.rollout.about = (
                f"Episode 0 of the evaluation at step {self.step} of {spec.agent}/{spec.task}/seed={seed}, recorded "
                f"while it was scored: its return, {float(result[k, 0, 0])!r}, is the evals.parquet row with step "
                f"{self.step} and episode 0.")
            try:
                if capture.error is not None:
                    raise RuntimeError(capture.error)
                record.write(path, [(capture.rollout, capture.env)], f"harness-{spec.suite}",
                             f"{spec.agent}/{spec.task}/seed={seed}/step={self.step}", capture.camera)
            except Exception as e:
                self.report(Progress(spec.name, self.step, self.cfg["steps"], 0.0, event=f"recording failed: {e}"))
                continue
            self.report(Progress(spec.name, self.step, self.cfg["steps"], 0.0,
                                 event=f"recorded seed {seed} in {time.perf_counter() - began:.1f} s"))

    def save_policies(self) -> None:
        for k, seed in enumerate(self.spec.seeds):
            if k not in self.failed:
                policy.save(store.policy_path(self.spec.run_dir(seed), self.step), self.agent, k)


def train_group(spec: GroupSpec, report: Callable[[Progress], None],
                should_stop: Callable[[], bool] = lambda: False) -> bool:
    """Train (or resume) one run group; returns False if it stopped early at `should_stop`."""
    group = RunGroup(spec, report)
    try:
        resumed = group.load_checkpoint()
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError) as e:
        # The checksum held, but the content is not this group's state: skip it, as a corrupt one.
        report(Progress(spec.name, 0, spec.config["steps"], 0.0, event=f"warning: checkpoint "
                        f"{spec.checkpoint_path} does not hold this group's state ({type(e).__name__}: {e}); "
                        "ignoring it and starting from step 0"))
        group, resumed = RunGroup(spec, report), False
    if resumed:
        report(Progress(spec.name, group.step, spec.config["steps"], 0.0, event=f"resumed at step {group.step}"))
    group.write_configs()
    for seed in spec.seeds:
        runstate.start(spec.run_dir(seed), group.step)
    if not group.train_loop(should_stop):
        group.persist(runstate.stop)
        report(Progress(spec.name, group.step, spec.config["steps"], 0.0, event=f"stopped at step {group.step}"))
        return False
    group.persist(runstate.finish)
    group.save_policies()
    checkpoint.remove(spec.checkpoint_path)
    report(Progress(spec.name, group.step, spec.config["steps"], 0.0, event="done"))
    return True
