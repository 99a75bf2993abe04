"""User mistakes: the command line prints them as one line and exits with code 2."""

import difflib


class UserError(Exception):
    """Bad input from the user (a suite, a flag, a results folder), never a bug of ours."""


def unknown(kind: str, name: str, choices: list[str], listed: str = "valid") -> UserError:
    """'unknown task 'walker-rn'; did you mean walker-run? valid: ...' with closest match first;
    `listed` says what the choices are where not every one is valid."""
    close = difflib.get_close_matches(name, choices, n=3, cutoff=0.5)
    rest = [c for c in choices if c not in close]
    hint = f"; did you mean {' or '.join(close)}?" if close else ";"
    shown = close + rest
    more = f", ... ({len(shown) - 12} more)" if len(shown) > 12 else ""
    return UserError(f"unknown {kind} {name!r}{hint} {listed}: {', '.join(shown[:12])}{more}")
