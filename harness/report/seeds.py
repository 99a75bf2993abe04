"""The section on how many seeds a claim needs (`harness.seedcount`), for every cell and the pairs of
the pairs table."""

from harness import seedcount
from harness.report.context import Context


def section(ctx: Context) -> list[str]:
    """Nothing where no pair is compared."""
    if ctx.final.empty:
        return []
    needs = seedcount.pairs(ctx.final, ctx.pairs, None, ctx.seed, ctx.reps)
    if needs.empty:
        return []
    cells = seedcount.final_cells(ctx.final)
    ctx.tables |= {"seed_half_widths": cells, "seeds_needed": needs}
    return ["### How many seeds", "",
            "Each cell at its final evaluation, and each pair of the table above where both stood, the difference "
            "to detect being the one observed; `harness seeds FOLDER --a A --b B [--delta D]` gives one pair's "
            "rows, or those for another difference.", "", *seedcount.section(cells, needs, ctx.seed, ctx.reps)]
