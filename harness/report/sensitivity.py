"""The sensitivity sections: a sweep's final return against its swept value, task by task; for an α
sweep, set against learned-α `sac` and read by the α study's pre-registered rule (`reading`,
reports/alpha-100k/README.md)."""

from collections.abc import Mapping

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from harness import stats
from harness.report.bands import band_name, bandless_note, curve, few_seeds
from harness.report.builtin import natural
from harness.report.context import Context
from harness.report.markdown import file_name, image, md_table, md_text
from harness.report.scores import RUN_KEYS
from harness.report.style import Style, figure_text, fmt_steps, legend, panels, return_axis

LAST_EVALS = 3  # the sensitivity figure's second measure: the mean over each seed's last evaluations
REFERENCE = {"alpha": "sac"}  # a swept key's learned counterpart, drawn beside the sweep


def reference_for(key: str, rest: str) -> str | None:
    """The learned counterpart drawn beside a sweep of `key`; none for a slice of a grid (`rest`, the
    other keys' settings), since the counterpart ran with none of them."""
    return None if rest else REFERENCE.get(key)


def learned_alpha(train: pd.DataFrame, task: str, step: int) -> np.ndarray:
    """`sac`'s α per seed on `task` at its last training episode ending at or before `step`."""
    ends = train[(train["agent"] == "sac") & (train["task"] == task) & (train["step"] <= step)].dropna(subset=["alpha"])
    return ends.loc[ends.groupby("seed")["step"].idxmax(), "alpha"].to_numpy(float) if len(ends) else np.array([])


def reading(r: Mapping[str, float]) -> str:
    """What one member's row shows against the reference, by the α study's pre-registered rule
    (reports/alpha-100k/README.md): a difference counts where the paired interval leaves out 0 and at
    least four fifths of the pairs share its sign; where fewer agree, one seed apart may have fooled
    the paired interval, and Welch's decides. A paired interval that holds 0 is a match, with its
    half-width as the study's precision there, not a proof of equality."""
    lo, hi = r["paired_lo"], r["paired_hi"]
    if not np.isfinite(lo):
        return "-"
    if lo <= 0 <= hi:
        return f"matches (half-width {(hi - lo) / 2:.1f})"
    if 5 * r["same_sign"] >= 4 * r["n_pairs"]:
        return f"{'higher' if lo > 0 else 'lower'} (paired)"
    if r["diff_lo"] > 0 or r["diff_hi"] < 0:
        return f"{'higher' if r['diff_lo'] > 0 else 'lower'} (Welch; the seeds disagree)"
    return "not shown (the seeds disagree; Welch holds 0)"


def sensitivity(scores: pd.DataFrame, train: pd.DataFrame, members: dict[str, float], key: str,
                style: Style, rest: str = "") -> tuple[Figure, pd.DataFrame]:
    """Final return (and the mean over the last LAST_EVALS evaluations) against the swept value, per
    task; for an alpha sweep, learned-alpha `sac` as a horizontal band and its final alpha marked.
    A slice of a grid (`rest`) has no reference (`reference_for`).

    Each task is read at the furthest step that every member and the reference reached, so a
    member still training is never set beside finished ones, and both measures hold the same seeds.
    """
    reference = reference_for(key, rest)
    name = {"alpha": "α"}.get(key, figure_text(key))
    swept_name = f"fixed {name}" if reference else name  # "fixed" only beside a learned counterpart
    d = scores[scores["agent"].isin([*members, reference])]
    tasks = sorted(d.loc[d["agent"].isin(members), "task"].unique())
    values = sorted(set(members.values()))
    log = values[0] > 0
    has_reference = reference is not None and (d["agent"] == reference).any()
    grid = panels(len(tasks), rows=2 if has_reference else 1, height=2.6 if has_reference else 3.2)
    rows = []
    entries: dict[str, object] = {}
    lone: set[str] = set()
    for i, task in enumerate(tasks):
        ax = grid.axes[0, i]
        t = d[d["task"] == task]
        step = int(t.groupby(RUN_KEYS)["step"].max().min())
        t = t[t["step"] <= step]
        final = t[t["step"] == step]
        recent = t[t.groupby(RUN_KEYS)["step"].rank(ascending=False, method="first") <= LAST_EVALS]
        recent = recent.groupby(RUN_KEYS, as_index=False)["return"].mean()
        lo, hi = np.inf, -np.inf
        title = f"{figure_text(task)}, at {fmt_steps(step)} steps"
        for data, ls, label in ((final, "-", "final evaluation"), (recent, "--", f"mean of last {LAST_EVALS}")):
            swept = data[data["agent"].isin(members)].assign(at=lambda x: x["agent"].map(members))
            c = curve(swept.rename(columns={"step": "at_step", "at": "step"}), "return", style.band)
            if few_seeds(c, style.band):
                lone.add(f"{swept_name} on {figure_text(task)}")
            entries[f"{swept_name}: {label}"], = ax.plot(c["step"], c["mean"], color="0.2", ls=ls, marker="o", ms=4)
            ax.fill_between(c["step"], c["lo"], c["hi"], color="0.2", alpha=0.12, lw=0)
            lo, hi = min(lo, c["lo"].min()), max(hi, c["hi"].max())
            ref = data[data["agent"] == reference]
            ref_returns = ref["return"].to_numpy(float)
            for r in c.itertuples():
                mine = swept[swept["at"] == r.step]
                own = mine["return"].to_numpy(float)
                row = {"task": task, "agent": next(a for a, v in members.items() if v == r.step), key: r.step,
                       "measure": label, "step": step, "n_seeds": r.n, "mean": r.mean, "lo": r.lo, "hi": r.hi,
                       "band": style.band}
                if len(ref_returns):  # the difference from the learned counterpart: Welch, and paired by seed
                    diff_lo, diff_hi = stats.welch_interval(own, ref_returns)
                    pairs = mine.merge(ref, on="seed", suffixes=("", "_ref"))
                    pair_lo, pair_hi = stats.paired_interval(pairs["return"], pairs["return_ref"])
                    by_seed = pairs.sort_values("seed")
                    seed_diffs = (by_seed["return"] - by_seed["return_ref"]).to_numpy(float)
                    # The paired interval's centre: the mean over the seeds both sides have, which
                    # parts from the difference of means where a seed is missing on one side.
                    paired_mean = float(seed_diffs.mean()) if len(seed_diffs) else np.nan
                    # How many seeds agree with its sign: a paired interval that one seed apart
                    # could fool (its weak case, in `sensitivity_rows`) needs most of them.
                    mean_sign = np.sign(paired_mean) if len(seed_diffs) else 0.0
                    row |= {f"minus_{reference}": r.mean - ref_returns.mean(), "diff_lo": diff_lo, "diff_hi": diff_hi,
                            "n_pairs": len(pairs), "paired_mean": paired_mean, "paired_lo": pair_lo, "paired_hi": pair_hi,
                            "pair_correlation": pairs["return"].corr(pairs["return_ref"]) if len(pairs) > 2 else np.nan,
                            "by_seed": " ".join(f"{d:+.1f}" for d in seed_diffs),
                            "same_sign": int((np.sign(seed_diffs) == mean_sign).sum()) if mean_sign else 0}
                    row["reading"] = reading(row)
                rows.append(row)
            if len(ref):
                ref_curve = curve(ref.assign(step=0), "return", style.band)
                if few_seeds(ref_curve, style.band):
                    lone.add(f"{reference} on {figure_text(task)}")
                b = ref_curve.iloc[0]
                ax.axhspan(b["lo"], b["hi"], color=style.color(reference), alpha=0.12, lw=0)
                entries[f"learned {name} ({reference}): {label}"] = ax.axhline(b["mean"], color=style.color(reference),
                                                                             lw=1.5, ls=ls)
                lo, hi = min(lo, b["lo"]), max(hi, b["hi"])
                rows.append({"task": task, "agent": reference, "measure": label, "step": step, "n_seeds": int(b["n"]),
                             "mean": b["mean"], "lo": b["lo"], "hi": b["hi"], "band": style.band})
        alphas = learned_alpha(train, task, step) if key == "alpha" and reference else np.array([])
        if len(alphas):
            # On a log axis the geometric mean is the centre; the span shows every seed's final alpha.
            centre = float(np.exp(np.log(alphas).mean()))
            for axis in grid.axes[:, i]:
                axis.axvspan(alphas.min(), alphas.max(), color=style.color(reference), alpha=0.15, lw=0)
                entries["where learned α ends: geometric mean, span over seeds"] = axis.axvline(
                    centre, color=style.color(reference), ls=":", lw=1.5)
            title += f"\nlearned α ends at {centre:.2g} ({alphas.min():.2g}–{alphas.max():.2g})"
            for r in rows:  # how far each member sits from where learning put α, in decades
                if r["task"] == task and r["agent"] in members:
                    r["decades_from_learned"] = float(np.log10(r[key] / centre))
            rows.append({"task": task, "agent": reference, "measure": f"final {key}, geometric mean over seeds",
                         key: centre, "step": step, "n_seeds": len(alphas), "lo": alphas.min(), "hi": alphas.max()})
        return_axis(ax, style, title, lo, hi)
        if has_reference:
            # The study's question read directly: each member's difference from the reference, with
            # the interval paired by seed (sensitivity_rows says why), against a line at 0.
            below = grid.axes[1, i]
            diffs = [r for r in rows if r["task"] == task and r["measure"] == "final evaluation"
                     and r["agent"] != reference and np.isfinite(r.get("paired_mean", np.nan))]
            below.axhline(0, color=style.color(reference), lw=1.2)
            if diffs:  # a task may have members but no reference runs yet
                gap = np.array([r["paired_mean"] for r in diffs])
                err = np.array([[r["paired_lo"] for r in diffs], [r["paired_hi"] for r in diffs]]) - gap
                entries[f"fixed {name} − learned, final evaluation: mean over seeds with paired 95% t interval"] = (
                    below.errorbar([r[key] for r in diffs], gap, yerr=np.abs(err), fmt="o", color="0.2", ms=4,
                                   capsize=3, lw=1.2))
            below.set_ylabel(f"{swept_name} − {reference} (return)")
            below.grid(alpha=0.3)
        for axis in grid.axes[:, i]:
            if log:
                axis.set_xscale("log")
                axis.set_xlim(values[0] / 1.6, values[-1] * 1.6)
            axis.set_xticks(values, [f"{v:g}" for v in values])
            axis.xaxis.set_minor_formatter(NullFormatter())
        grid.axes[-1, i].set_xlabel(swept_name + (" (log scale)" if log else ""))
    legend(grid, [[(handle, label) for label, handle in entries.items()]])
    grid.fig.suptitle(f"Sensitivity to {name}" + (f" at {figure_text(rest)}" if rest else "")
                      + f"\n(mean over seeds; band: {band_name(style.band)}{bandless_note(sorted(lone))})")
    table = pd.DataFrame(rows)
    # Counts stay whole numbers in the CSV although the reference's rows have none.
    return grid.fig, table.astype({c: "Int64" for c in ("n_pairs", "same_sign") if c in table})


def sensitivity_rows(table: pd.DataFrame, key: str) -> list[str]:
    """Each member at its task's final evaluation against the learned counterpart, as a markdown table
    with both intervals of the difference and the count of comparisons it makes."""
    reference = REFERENCE.get(key)
    rows = table[(table["measure"] == "final evaluation") & (table["agent"] != reference)]
    if reference is None or f"minus_{reference}" not in rows or rows[f"minus_{reference}"].isna().all():
        return []
    rows = rows[rows[f"minus_{reference}"].notna()]  # a task with members but no reference runs has no row

    def interval(lo: float, hi: float) -> str:
        return f"[{lo:+.1f}, {hi:+.1f}]" if np.isfinite(lo) else "-"

    decades = "decades_from_learned" in rows and rows["decades_from_learned"].notna().any()
    body = [[r.task, f"{r[key]:g}", *([f"{r.decades_from_learned:+.2f}" if np.isfinite(r.decades_from_learned) else "-"] if decades else []), f"{int(r.step):,}",
             int(r.n_seeds), f"{r['mean']:.1f}",
             f"{r[f'minus_{reference}']:+.1f}", interval(r.diff_lo, r.diff_hi),
             f"{r.paired_mean:+.1f} {interval(r.paired_lo, r.paired_hi)} ({int(r.n_pairs)}"
             + (f", r = {r.pair_correlation:.2f})" if np.isfinite(r.pair_correlation) else ")"),
             f"{r.by_seed} ({int(r.same_sign)}/{int(r.n_pairs)})", r.reading]
            for _, r in rows.iterrows()]
    n = len(body)
    name = {"alpha": "α"}.get(key, key)
    return [f"Each fixed {name} at its task's final evaluation above, against `{reference}` there: the difference "
            "of mean returns with two 95% t intervals. Welch's treats the two sides as independent samples. The "
            "paired one takes the difference seed by seed, centred on its mean over the seeds both sides have (the "
            "difference of means unless a seed is missing on one side): seeds are independent draws, so their pairs are too, "
            "and where a seed's two runs share its random streams they move together, which narrows it (under one "
            "seeding scheme, arms that differ only in a scalar such as α draw the same initial weights, warm-up "
            "actions and environment starts); r is the correlation of the pairs. Its weak case: where one "
            "arm's seeds fail now and then, five seeds often hold no failure and it sits tight around the "
            "others (coverage about 0.7 at one failure in five, simulated in `tests/test_stats.py`, against Welch's "
            "0.89): read its row's differences by seed before trusting it where one stands apart; beside them, how many "
            "seeds share the sign of the mean difference. "
            + "Reading, by the rule the α study fixed before its results: a difference is shown where the paired "
            "interval leaves out 0 and at least four fifths of the pairs share its sign, and where fewer do, only if "
            "Welch's leaves out 0 too; \"matches\" means the paired interval holds 0, with its half-width beside it: "
            "differences beyond the interval's ends are ruled out, smaller ones are not. "
            + (f"Decades from learned {name}: log₁₀ of the member's {name} over the geometric mean of learned "
               f"{name}'s final values on that task (−1: ten times smaller). " if decades else "") +
            f"The table makes {n} comparison{'s' if n != 1 else ''}: were every member alike to `{reference}`, "
            f"about {0.05 * n:.2g} of the intervals of either kind would still leave out 0 by chance alone.", "",
            md_table(["task", name, *([f"decades from learned {name}"] if decades else []), "step", "seeds", "mean",
                      f"− {reference}", "Welch 95%", "paired: mean, 95% (pairs, r)", "by seed (same sign)", "reading"],
                     body), ""]


def section(ctx: Context) -> list[str]:
    """One section per sweep, each with its figure and table; a sweep stands where two of its members
    have evaluations of done runs (one just started has none yet, and a foreign folder's may have
    been left out)."""
    out = []
    evaluated = set(ctx.final["agent"])
    for (base, key, rest), members in sorted(ctx.sweeps.items(), key=lambda s: (s[0][0], s[0][1], natural(s[0][2]))):
        members = {agent: value for agent, value in members.items() if agent in evaluated}
        if len(members) < 2:
            continue
        fig, table = sensitivity(ctx.final, ctx.train, members, key, ctx.style, rest)
        name = f"sensitivity_{file_name(key)}" + (f"_at_{file_name(rest)}" if rest else "")
        ctx.tables[name] = table
        values_text = ", ".join(f"{v:g}" for v in sorted(members.values()))
        learned = reference_for(key, rest)
        key_text, rest_text = md_text(key), md_text(rest)
        out += [f"## Sensitivity to {key_text}" + (f" at {rest_text}" if rest else ""), "",
                image(ctx.figure(fig, name), f"sensitivity to {key_text}"), "",
                f"{md_text(base, code=True)} at {len(members)} values of {key_text} ({values_text})"
                + (f", each with {rest_text}: one slice of a grid, with no learned counterpart run at those "
                   "settings" if rest else "") + ". Each task is read at the furthest "
                "step every member" + (f" and `{learned}`" if learned in set(ctx.scores["agent"]) else "")
                + " reached (in the panel's title), "
                f"so both measures hold the same seeds. Solid: the seeds' evaluation there; dashed: each seed's mean "
                f"over its last {LAST_EVALS} evaluations up to there. Band: {band_name(ctx.style.band)}."
                + (" The horizontal lines and bands are learned-α `sac` by the same two measures; the dotted line "
                   "is the geometric mean over seeds of its α at the last training episode up to that step "
                   "(train.parquet), the shaded span the range over seeds. The lower row is each fixed α's "
                   "difference from `sac` at the final evaluation, with the paired interval of the table below."
                   if learned == "sac" else "")
                + f" `tables/{name}.csv` has every point, by both measures.", "",
                *sensitivity_rows(table, key)]
    return out
