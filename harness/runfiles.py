"""A group's files in each seed's run folder: config.json, the rows of evals.parquet, train.parquet
and values.parquet, and status.json (through runstate's transitions)."""

from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from harness import agentcode, runstate, seeding, store
from harness.group import GroupSpec
from harness.registry import canonical


class RunFiles:
    """Every seed's rows, `rows[kind][lane]` for kind evals, train and values, which the loop adds
    to and a checkpoint keeps, and the files they are written to."""

    def __init__(self, spec: GroupSpec, config_hash: str, obs_dim: int, act_dim: int, value_protocol: str,
                 return_scale: tuple[float, float] | None) -> None:
        self.spec, self.hash, self.return_scale = spec, config_hash, return_scale
        self.obs_dim, self.act_dim, self.value_protocol = obs_dim, act_dim, value_protocol
        self.owner = canonical(spec.base or spec.agent)  # whose name an own metric's column takes
        self.schemas = {"evals": store.EVAL_SCHEMA, "train": store.train_schema(spec.agent_spec.cls.train_metrics),
                        "values": store.VALUE_SCHEMA}
        self.rows: dict[str, list[list[dict]]] = {kind: [[] for _ in spec.seeds] for kind in self.schemas}

    def column(self, metric: str) -> str:
        """The train.parquet column of a metric the agent's `update` returns: its own name where the
        agent declares it (`train_metrics`), else one named after the agent (`store.own_column`): the
        agent's name as run folders spell it, a variant's that of the agent it is a variant of."""
        if metric in self.spec.agent_spec.cls.train_metrics:
            return metric
        return store.own_column(self.owner, metric)

    def schema(self, kind: str, rows: list[dict]) -> pa.Schema:
        """The schema of one seed's `kind` rows: train.parquet's also has a column for each metric of the
        agent's own that the rows hold (`column`)."""
        if kind != "train":
            return self.schemas[kind]
        fixed = set(self.schemas["train"].names)
        own = tuple(sorted({key for row in rows for key in row if isinstance(key, str)} - fixed))
        return store.train_schema(self.spec.agent_spec.cls.train_metrics, own)

    def write_configs(self, step: int) -> None:
        """config.json per seed, (re)started at `step`; `starts` keeps every (re)start's step, commit
        and machine, so a run that was resumed elsewhere or on newer code says so."""
        spec, cfg = self.spec, self.spec.config
        start = {"step": step, "time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "git_commit": store.git_commit(), "machine": store.machine(),
                 "torch_threads": torch.get_num_threads()}
        code = agentcode.identity(spec.base or spec.agent)
        for seed in spec.seeds:
            path = spec.run_dir(seed) / "config.json"
            starts = (store.read_config(path.parent) or {}).get("starts", []) if step else []
            store.write_json(path, {
                "suite": spec.suite, "agent": spec.agent, "base_agent": spec.base or spec.agent,
                "overrides": spec.overrides, "task": spec.task, "seed": seed,
                "group_seeds": spec.seeds, "config": cfg, "config_hash": self.hash,
                # What a report needs of the agent and the task, so that it needs neither's code.
                "soft_critic": bool(spec.agent_spec.cls.soft_value), "obs_dim": self.obs_dim, "act_dim": self.act_dim,
                "return_scale": self.return_scale, "agent_code": code,
                "versions": store.versions(), "git_commit": start["git_commit"], "device": spec.device,
                "protocol": {
                    "eval_episodes": cfg["eval_episodes"], "eval_every": cfg["eval_every"],
                    "eval_policy": "deterministic",
                    "eval_action": spec.agent_spec.cls.eval_action,
                    "random_streams": f"{seeding.SCHEME}: SeedSequence(seed, spawn_key=(purpose,)) for purposes "
                                      f"{', '.join(seeding.PURPOSES)}",
                    "steps": "environment control steps",
                    "time_limit": "truncation, bootstrapped",
                    "value_episodes": self.value_protocol,
                },
                "starts": [*starts, start],
            })

    def persist(self, step: int, failed: dict[int, dict],
                transition: Callable[[Path, int, float | None], None]) -> None:
        """Write every seed's parquet files, then its status at `step` by `transition` (runstate's
        `progress`, `stop` or `finish`); a failed seed (`failed`: lane -> step and reason) keeps its failure."""
        for k, seed in enumerate(self.spec.seeds):
            run = self.spec.run_dir(seed)
            for kind in self.schemas:
                store.write_rows(run / f"{kind}.parquet", self.rows[kind][k], self.schema(kind, self.rows[kind][k]))
            evals = self.rows["evals"][k]
            last = [r["return"] for r in evals if r["step"] == evals[-1]["step"]] if evals else []
            last_eval = float(np.mean(last)) if last else None
            if k in failed:
                runstate.fail(run, failed[k]["step"], failed[k]["reason"], last_eval)
            else:
                transition(run, step, last_eval)
