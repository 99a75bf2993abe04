"""The section on Q estimates against measured returns: whether each critic overestimates the
return it is trained to predict."""

import warnings

import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from harness.report.bands import band_name, bandless_note, curve, few_seeds
from harness.report.builtin import ordered, soft_value
from harness.report.context import Context
from harness.report.markdown import image, md_text
from harness.report.scores import seed_scores
from harness.report.style import Style, agent_entries, figure_text, finish_axis, legend, panels


def soft_critics(runs: pd.DataFrame) -> set[str]:
    """The agents whose critic learns a soft value (SAC's, and variants of it): they are compared
    with soft returns, never with plain ones. A run's config.json says so (`soft_critic`); for a run
    made before it did, a built-in agent's class tells, and any other agent is taken as plain, with
    one warning: the report imports no code that a results folder names. Runs not started yet have
    no config.json, nor a critic to compare."""
    soft, untold = set(), set()
    started = runs[runs["configured"]]
    for agent, base, said in started[["agent", "base_agent", "soft_critic"]].itertuples(index=False):
        if pd.isna(said):
            said = soft_value(base)
        if pd.isna(said):
            untold.add(agent)
        elif said:
            soft.add(agent)
    if untold - soft:
        warnings.warn(f"the config.json of {', '.join(sorted(untold - soft))} does not say whether its critic is soft "
                      "(made before it did), and the report imports no agent code: compared with the plain "
                      "discounted return", stacklevel=2)
    return soft


def overestimation_figure(scores: pd.DataFrame, values: pd.DataFrame, soft_agents: set[str],
                          style: Style) -> Figure | None:
    """Each critic against the return it is trained to predict, on the policy it evaluates (as in the
    TD3 paper's Figure 1), the baseline drawn heavy and alone with its band where many agents share an
    axes (`Style.emphasised`): a soft critic's Q(s0, a0 ~ pi) against the Monte Carlo soft return of the
    stochastic policy (values.parquet), a plain critic's Q(s0, pi(s0)) against the discounted return
    of the deterministic policy (evals.parquet). Soft and plain values are on separate rows."""
    soft = seed_scores(values, ("q_initial", "soft_return"))
    plain = scores[~scores["agent"].isin(soft_agents)]
    rows = [(d, target, label) for d, target, label in (
        (soft, "soft_return", "soft value from $s_0$"), (plain, "discounted_return", "discounted return from $s_0$"))
        if not d.empty]
    if not rows:
        return None
    tasks = sorted(set(scores["task"]) | set(soft["task"]))
    grid = panels(len(tasks), rows=len(rows))
    heavy = style.emphasised(set(soft["agent"]) | set(plain["agent"]))
    agents = []
    lone: set[str] = set()
    for r, (data, target, label) in enumerate(rows):
        for i, task in enumerate(tasks):
            ax, t = grid.axes[r, i], data[data["task"] == task]
            for agent in ordered(t["agent"].unique()):
                agents.append(agent)
                g = t[t["agent"] == agent]
                for column, ls in (("q_initial", "-"), (target, "--")):
                    c = curve(g, column, style.band)
                    if few_seeds(c, style.band):
                        lone.add(f"{style.label(agent)} on {figure_text(task)}")
                    ax.plot(c["step"], c["mean"], color=style.color(agent), ls=ls,
                            **({"lw": 2.6, "zorder": 3} if agent == heavy else {"lw": 1.6 if heavy is None else 1.0}))
                    if heavy is None or agent == heavy:
                        ax.fill_between(c["step"], c["lo"], c["hi"], color=style.color(agent), alpha=0.12, lw=0)
            finish_axis(ax, figure_text(task) if r == 0 else None, label)
            ax.set_xlabel("environment steps")
    styles = [(Line2D([], [], color="0.3", lw=1.6), "critic's Q at the first state"),
              (Line2D([], [], color="0.3", lw=1.6, ls="--"), "return it predicts, measured")]
    legend(grid, [agent_entries(ordered(set(agents)), style, heavy), styles])
    whose = f" of {figure_text(heavy)} alone" if heavy else ""
    grid.fig.suptitle(f"Critic estimate vs the return it is trained to predict\n(mean over seeds; band{whose}: "
                      f"{band_name(style.band)}{bandless_note(sorted(lone))})")
    return grid.fig


def section(ctx: Context) -> list[str]:
    if ctx.evals.empty:
        return []
    scores, values = ctx.scores, ctx.values
    soft_agents = soft_critics(ctx.runs)
    over = overestimation_figure(scores, values, soft_agents, ctx.style)
    if not over:
        return []
    heavy = ctx.style.emphasised(set(values["agent"]) | set(scores.loc[~scores["agent"].isin(soft_agents), "agent"]))
    missing = sorted(a for a in scores["agent"].unique() if a in soft_agents and a not in set(values["agent"]))
    soft_text = ("Soft critics (SAC; the top row): Q(s0, a0) at a sampled first action against the soft "
                 "return Σ γ^t r_t − α Σ_{t≥1} γ^t log π(a_t|s_t) of the stochastic policy, from the extra "
                 "episodes each evaluation plays (`value_episodes`). ") if not values.empty else ""
    plain_text = ("Plain critics (TD3, DDPG): Q(s0, π(s0)) against the discounted return of the deterministic "
                  "evaluation episodes. ") if not scores[~scores["agent"].isin(soft_agents)].empty else ""
    out = ["## Q estimates against measured returns", "",
           image(ctx.figure(over, "overestimation"), "overestimation"), "",
           "Each critic against the return it is trained to predict, measured by Monte Carlo on the policy it "
           f"evaluates. {soft_text}{plain_text}Solid above dashed: the critic's estimate at the first state "
           f"is above the return measured from that state. Band: {band_name(ctx.style.band)}"
           + (f", drawn for {md_text(heavy)} alone, whose lines are the thick ones" if heavy else "") + ".", ""]
    if missing:
        out += [f"No soft-return measurements for {', '.join(map(md_text, missing))} (results made before "
                "`values.parquet`): their soft critics are not compared with a plain return.", ""]
    return out
