"""The report's title, the folders it is made from and when, and how its returns are measured."""

from datetime import datetime, timezone

from harness.report.context import Context
from harness.report.markdown import md_text
from harness.report.protocol import protocol_text


def section(ctx: Context) -> list[str]:
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    sources = ", ".join(md_text(d, code=True) for d in ctx.directories)
    return [f"# Report: {' + '.join(md_text(d.resolve().name) for d in ctx.directories)}", "",
            f"Made from {sources} on {now}. Returns: {protocol_text(ctx.style.protocol)} (from the runs' "
            "`config.json`); a seed's score at a step is the mean over its evaluation episodes there.", ""]
