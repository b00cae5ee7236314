"""Before and after in one session: ``bench/loop.py`` run alternately on two revisions, several pairs.

This machine is shared and its speed moves with its load, so a figure measured an hour ago is no
baseline. This bench checks out each revision into a temporary worktree (``git worktree add
--detach``; the checkout in use is not touched), then runs ``bench/loop.py`` with the same arguments
on before, after, before, after... and prints each run's figures and, per pair, the ratio after /
before of the service's own CPU, with the median ratio over the pairs:

    python bench/ab.py --before e8f3d27 --after HEAD --pairs 3 -- --seconds 10 --fifo 10
    python bench/ab.py --before e8f3d27 --after HEAD --pairs 3 -- --seconds 10 --fifo 10 --gait 0.2

Each tree runs its own ``bench/loop.py`` with this interpreter (the tree's directory comes first on
its import path, so its own modules are measured); both must accept the arguments given. A
revision may also be ``.``: this checkout as it is, uncommitted changes and built extensions
included.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FIGURES = {  # name -> (pattern in bench/loop.py's output, unit)
    "service": (r"the service itself\s+([\d.]+) %", "%"),
    "process": (r"whole process\s+([\d.]+) %", "%"),
    "sim": (r"simulated hardware\s+([\d.]+) %", "%"),
    "pi3": (r"Pi 3B\+ estimate: the service itself\s+([\d.]+) %", "%"),
    "wakes": (r"wake-ups per second \(voluntary context switches\): (\d+)", "/s"),
    "p99": (r"worst p99 jitter of the >= 10 Hz tasks: ([\d.]+) ms", "ms"),
    "control_hz": (r"^control\s+[\d.]+\s+([\d.]+)", "Hz"),
    "load": (r"load average at start ([\d.]+)", ""),
}


def figures(output: str) -> dict[str, float | None]:
    found: dict[str, float | None] = {}
    for name, (pattern, _) in FIGURES.items():
        m = re.search(pattern, output, re.MULTILINE)
        found[name] = float(m.group(1)) if m else None
    return found


def checkout(rev: str, into: Path) -> Path:
    """``rev``'s tree in a detached worktree under ``into`` (``.`` = this checkout itself)."""
    if rev == ".":
        return REPO
    path = into / re.sub(r"[^\w.-]", "_", rev)
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "-q", "--detach", str(path), rev], check=True)
    return path


def run_loop(tree: Path, loop_args: list[str], timeout_s: float) -> dict[str, float | None]:
    proc = subprocess.run(
        [sys.executable, str(tree / "bench" / "loop.py"), *loop_args],
        cwd=tree,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    if proc.returncode != 0:
        sys.exit(f"bench/loop.py failed in {tree} (rc {proc.returncode}):\n{proc.stderr[-2000:]}")
    return figures(proc.stdout)


def row(label: str, f: dict[str, float | None]) -> str:
    cells = [label] + ["-" if f[k] is None else f"{f[k]:g}" for k in FIGURES]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="git revision (or . for this checkout)")
    ap.add_argument("--after", required=True, help="git revision (or . for this checkout)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds allowed for one run")
    ap.add_argument("loop_args", nargs=argparse.REMAINDER, help="-- then bench/loop.py's arguments")
    args = ap.parse_args()
    loop_args = args.loop_args[1:] if args.loop_args[:1] == ["--"] else args.loop_args
    if not 1 <= args.pairs <= 20:
        ap.error("--pairs must be 1..20")
    with tempfile.TemporaryDirectory(prefix="bauv-ab-") as tmp:
        trees: list[Path] = []
        try:
            trees = [checkout(args.before, Path(tmp)), checkout(args.after, Path(tmp))]
            print(f"bench/loop.py {' '.join(loop_args)}: before = {args.before}, after = {args.after}")
            print("| run | " + " | ".join(f"{k} ({u})" if u else k for k, (_, u) in FIGURES.items()) + " |")
            print("|" + "---|" * (len(FIGURES) + 1))
            ratios: list[float] = []
            for pair in range(1, args.pairs + 1):
                before = run_loop(trees[0], loop_args, args.timeout)
                print(row(f"{pair} before", before), flush=True)
                after = run_loop(trees[1], loop_args, args.timeout)
                print(row(f"{pair} after", after), flush=True)
                if before["service"] and after["service"] is not None:
                    ratios.append(after["service"] / before["service"])
            if ratios:
                print(
                    "the service itself, after / before: "
                    + ", ".join(f"{r:.2f}" for r in ratios)
                    + f" (median {statistics.median(ratios):.2f})"
                )
        finally:
            for tree in trees:
                if tree != REPO:
                    subprocess.run(
                        ["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False
                    )


if __name__ == "__main__":
    main()
