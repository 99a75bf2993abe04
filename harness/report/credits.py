"""The Published references section: each source of the published numbers, its licence and its
protocol as it states it."""

from harness import reference
from harness.report.context import Context
from harness.report.markdown import md_table


def section(ctx: Context) -> list[str]:
    """The same in every report: what the published numbers are and whose."""
    lic = reference.licenses()
    rows = [[r["label"], r["source"], r["license"],
             *(r[key].replace(reference.UNKNOWN, "?") for key in reference.PROTOCOL)] for _, r in lic.iterrows()]
    return ["## Published references", "",
            "From `harness/data/published_returns.csv` (see `harness/data/README.md`), with each source's protocol "
            "as it states it (? where it does not): whether the number is an evaluation or a logged episode, the "
            "episodes per seed it averages, the evaluation policy, the action repeat and what a step counts. Read "
            "each row's `note` too before comparing. Points beyond our last evaluated step are left off the "
            "figures but stay in the tables.", "",
            md_table(["label", "source", "licence", *reference.PROTOCOL.values()], rows), ""]
