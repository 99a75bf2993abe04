"""The Final performance section: each cell's seeds at its final evaluation and at each budget, beside
the published numbers at the same step."""

import numpy as np
import pandas as pd

from harness import reference, stats
from harness.report.builtin import ordered
from harness.report.context import Context
from harness.report.markdown import fmt, md_table, md_text
from harness.report.protocol import protocol_text, shared_protocol
from harness.report.scores import BUDGETS, CELL_KEYS, snapshots


def summarize(values: pd.DataFrame) -> pd.DataFrame:
    """Per (agent, task): n seeds, mean, std (ddof=1), median and IQM of the seeds' returns."""
    rows = []
    for (agent, task), g in values.groupby(CELL_KEYS):
        x = g["return"].to_numpy()
        rows.append({"agent": agent, "task": task, "step": int(g["step"].max()), "n_seeds": len(x),
                     "mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if len(x) > 1 else np.nan,
                     "median": float(np.median(x)), "iqm": float(stats.iqm(x))})
    return pd.DataFrame(rows)


def published_at(refs: pd.DataFrame, ours: pd.Series, protocol: dict[str, str]) -> list[dict]:
    """Published means for this cell's agent and task at exactly its step, each as its text
    'label: mean ± std (n=k), z +1.2', its z (our mean's difference over the combined standard error)
    and whether its protocol differs from ours; the text adds '⚠ protocol: ...' with the fields that
    differ or that the source does not state."""
    hit = refs[(refs["agent"] == ours["agent"]) & (refs["task"] == ours["task"]) & (refs["env_steps"] == ours["step"])]
    out = []
    for _, r in hit.iterrows():
        spread = f" ± {r['std']:.1f}" if np.isfinite(r["std"]) else ""
        z = stats.welch_z(ours["mean"], ours["std"], ours["n_seeds"], r["mean_return"], r["std"], r["n_seeds"])
        z_text = f", z {z:+.1f}" if np.isfinite(z) else ""
        differs = reference.protocol_differences(r, protocol)
        flag = f" ⚠ protocol: {', '.join(differs)}" if differs else ""
        out.append({"text": f"{r['label']}: {r['mean_return']:.1f}{spread} (n={r['n_seeds']}){z_text}{flag}",
                    "z": z, "differs": bool(differs)})
    return out


def performance_table(scores: pd.DataFrame, runs: pd.DataFrame, refs: pd.DataFrame) -> pd.DataFrame:
    """Long table, one row per (budget, agent, task), with the published numbers at the same step."""
    planned = runs.groupby(CELL_KEYS)["planned_steps"].max()
    protocols = {key: shared_protocol(g) for key, g in runs.groupby(CELL_KEYS)}
    parts = []
    for label, vals in snapshots(scores).items():
        s = summarize(vals)
        if label != "final":
            s["step"] = BUDGETS[label]
        s.insert(0, "budget", label)
        s["planned_steps"] = pd.array([planned.get((a, t)) for a, t in zip(s["agent"], s["task"])], dtype="Int64")
        published = [published_at(refs, row, protocols[row["agent"], row["task"]]) for _, row in s.iterrows()]
        s["published"] = ["; ".join(p["text"] for p in ps) for ps in published]
        s["z_comparisons"] = [sum(np.isfinite(p["z"]) for p in ps) for ps in published]
        s["z_across_protocols"] = [sum(np.isfinite(p["z"]) and p["differs"] for p in ps) for ps in published]
        parts.append(s)
    out = pd.concat(parts, ignore_index=True)
    budget_rank = {b: i for i, b in enumerate(["final", *BUDGETS])}
    agent_rank = {a: i for i, a in enumerate(ordered(out["agent"]))}
    out = out.assign(_b=out["budget"].map(budget_rank), _a=out["agent"].map(agent_rank))
    return out.sort_values(["_b", "_a", "task"]).drop(columns=["_b", "_a"]).reset_index(drop=True)


def comparisons_text(g: pd.DataFrame) -> str:
    """How many z values one table shows and how many of them cross protocols, and what that many
    comparisons mean: about one in twenty reaches |z| ≥ 2 by chance alone, more with few seeds."""
    n, across = int(g["z_comparisons"].sum()), int(g["z_across_protocols"].sum())
    if n == 0:
        return "This table shows no z."
    plural = "s" if n != 1 else ""
    return (f"This table makes {n} comparison{plural} with a z, {across} of them across protocols (⚠). Were no "
            f"published mean truly different from ours, about {n / 20:.1f} of them would still reach |z| ≥ 2 by "
            "chance alone, and more with so few seeds, whose z has heavier tails than a normal one.")


def lines(perf: pd.DataFrame, protocol: dict[str, str]) -> list[str]:
    """The section's markdown: one table per budget."""
    out = ["## Final performance", "",
           f"Ours: {protocol_text(protocol)}. Evaluation return across seeds: mean ± std (ddof 1), median and IQM. "
           "`seeds` is the number of seeds in the cell. Published numbers are at the same environment step "
           "(mean ± std across their seeds); z is our mean minus theirs over the combined standard error "
           "√(s₁²/n₁ + s₂²/n₂), shown where both sides have a std and at least 2 seeds; with so few seeds it is "
           "a rough guide, not a significance test. ⚠ marks a published number measured otherwise than ours, "
           "with the fields that differ (? where its source does not say); the protocol of each source is under "
           "Published references.", ""]
    for label, g in perf.groupby("budget", sort=False):
        title = "At each cell's final evaluation" if label == "final" else f"At {label} steps"
        rows = []
        for r in g.itertuples():
            step = f"{r.step:,}" + (f" / {int(r.planned_steps):,}" if label == "final" and pd.notna(r.planned_steps)
                                    else "")
            mean_std = fmt(r.mean) + (f" ± {fmt(r.std)}" if np.isfinite(r.std) else "")
            rows.append([md_text(r.agent), md_text(r.task), r.n_seeds, step, mean_std, fmt(r.median), fmt(r.iqm),
                         r.published.replace("; ", "<br>") or "-"])
        step_col = "step / planned" if label == "final" else "step"
        out += [f"### {title}", "", md_table(["agent", "task", "seeds", step_col, "mean ± std", "median", "IQM",
                                              "published"], rows), "", comparisons_text(g), ""]
    return out


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return []
    if ctx.final.empty:
        return ["No run is done yet, so there are no final tables: the curves show the evaluations so far.", ""]
    perf = performance_table(ctx.final, ctx.runs, ctx.refs)
    ctx.tables["performance"] = perf
    return lines(perf, ctx.style.protocol)
