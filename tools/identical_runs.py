"""Check that a change leaves DMC runs as they were: the same fixed-seed tiny run trained by the code
of a base commit and by this working tree, then every run's evals.parquet and train.parquet compared
value for value, all but their timing columns (wall_time_s, steps_per_s).

    python tools/identical_runs.py BASE_COMMIT [--work DIR]

Exit status 0 where every file agrees, 1 where one differs (each difference printed).
"""

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
RUN = ["run", "--suite", "smoke", "--agents", "sac,td3", "--tasks", "cartpole-swingup,reacher-easy", "--steps", "1200",
       "--set", "hidden=16"]
TIMING = {"wall_time_s", "steps_per_s"}


def train(tree: Path, out: Path) -> None:
    """The tiny run with the harness of `tree` (first on the path, before any installed copy)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, "-c", "from harness.cli import main; main()", *RUN, "--out", str(out)],
                   cwd=tree, env=env, check=True)


def differences(base: Path, new: Path) -> list[str]:
    """What differs between the two results folders' parquet files, apart from timing columns."""
    found = []
    files = sorted(p.relative_to(base) for p in base.rglob("*.parquet") if p.name in ("evals.parquet", "train.parquet"))
    if not files:
        return [f"no results under {base}"]
    for rel in files:
        if not (new / rel).exists():
            found.append(f"{rel}: missing from the new run")
            continue
        a, b = (pd.read_parquet(root / rel) for root in (base, new))
        keep = [c for c in a.columns if c not in TIMING]
        if list(a.columns) != list(b.columns):
            found.append(f"{rel}: columns {list(a.columns)} against {list(b.columns)}")
        elif not a[keep].equals(b[keep]):
            found.append(f"{rel}: values differ\n{a[keep].compare(b[keep])}")
    print(f"compared {len(files)} files")
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", help="the commit whose code made the results before the change")
    parser.add_argument("--work", type=Path, help="folder for the base's code and both runs (default: a new one)")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="identical-runs-"))
    base_tree = work / "base"
    base_tree.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.base], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(base_tree)], input=archive, check=True)
    train(base_tree, work / "results-base")
    train(ROOT, work / "results-new")
    found = differences(work / "results-base" / "smoke", work / "results-new" / "smoke")
    for line in found:
        print(line)
    print("identical" if not found else f"{len(found)} file(s) differ")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
