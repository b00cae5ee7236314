"""The optional compiled build (setup.py, docs/architecture.md "The optional compiled build"), measured:
are its answers the pure-Python ones, and how much CPU does it save?

    python bench/compiled.py [--rounds 2] [--repeat 3] [--keep DIR]

1. Builds the compiled modules (setup.py's COMPILED, with its flags) from copies of the sources in a
   temporary directory: the checkout is not touched. Needs gcc, the Python headers and mypy (the dev
   extra). ``--keep DIR`` builds there instead and leaves it (PYTHONPATH=DIR then runs the compiled build).
2. Runs the same cases in worker processes, alternately on the checkout (pure Python) and on the build
   (compiled), ``--rounds`` times each: the fin estimator (``PoseEstimator.update``) on noisy lengths
   through a neutral hold, a tuna and a dolphin flap and a 90 deg turn that leaves the neutral fold
   (the mirror branch tracked), and the warm and cold forward kinematics. Each worker prints where its
   modules were loaded from (a .py or an extension), so the comparison is known to be real.
3. Prints, per case, whether every answer is the same float (every field of every estimate) and the
   largest difference, and the thread CPU per call of each, best of ``--repeat`` passes, with the
   ratio compiled / pure of the same round.

    python bench/compiled.py --loop 4 [--against MODULES] [--loop-args "--seconds 10 --fifo 10"]

instead runs the service itself: ``bench/loop.py --breakdown`` with the loop arguments, alternately on
the baseline and on the build of setup.py's COMPILED, ``--loop`` pairs. The baseline is the checkout
(pure Python), or with ``--against`` (setup.py paths, comma-separated, e.g.
``mechanism/kinematics.py,mechanism/estimator.py``) a second build of those modules only. It prints
each run's load average, ``modules:`` line (what each run loaded, so the comparison is known to be
real), the service's share of a core, the tasks' and the parts' CPU, and the worst p99 jitter.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mechanism", "onboard", "drivers", "protocol")  # what the compiled modules and this bench import
SIGMA_L_M = 8.4e-6  # the default wiper noise as a length (tests/test_fin_estimate.py)


# ------------------------------------------------------------------------------------------- build


def build(into: Path, modules: list[str] | None = None) -> float:
    """Copy the sources and setup.py into ``into`` and compile there in place (setup.py's COMPILED, or
    ``modules`` instead); the build's seconds."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, into / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    setup_py = (ROOT / "setup.py").read_text()
    if modules is not None:
        setup_py, n = re.subn(r"^COMPILED = \[.*?\]$", f"COMPILED = {modules!r}", setup_py, flags=re.M | re.S)
        if n != 1:
            sys.exit("compiled.py: setup.py has no one `COMPILED = [...]` list to replace")
    (into / "setup.py").write_text(setup_py)
    t0 = time.monotonic()
    run = subprocess.run(
        [sys.executable, "setup.py", "build_ext", "--inplace"],
        cwd=into,
        env={**os.environ, "BAUV_COMPILE": "1"},
        capture_output=True,
        text=True,
    )
    if run.returncode != 0:
        sys.exit(
            f"compiled.py: the build failed (exit {run.returncode}):\n{run.stdout[-3000:]}{run.stderr[-3000:]}"
        )
    return time.monotonic() - t0


# ------------------------------------------------------------------------------------------ worker


def _tracks() -> dict[str, Any]:
    """Pose sequences at 33 Hz (as tests/test_fin_estimate.py's), each from the neutral pose."""
    import numpy as np

    from mechanism.rotations import rot_x, rot_z

    t = np.arange(300) * 0.03
    ramp = np.clip(t / 3.0, 0.0, 1.0)

    def flap(plane_deg: float, amplitude_deg: float) -> Any:
        return rot_z(np.radians(plane_deg) * ramp) @ rot_x(
            np.radians(amplitude_deg) * np.sin(2 * np.pi * 0.18 * t) * ramp
        )

    return {
        "estimator, neutral hold": np.tile(np.eye(3), (300, 1, 1)),
        "estimator, tuna flap (plane -18 deg, 30 deg)": flap(-18.0, 30.0),
        "estimator, dolphin flap (plane 90 deg, 22 deg)": flap(90.0, 22.0),
        "estimator, turn to yaw 90 deg (mirror tracked)": rot_z(np.radians(90.0) * ramp),
    }


def _estimate_row(e: Any) -> list[Any]:
    return [
        e.R.ravel().tolist(),
        list(e.rpy_rad),
        list(e.sigma_rad),
        list(e.unobservable),
        e.sigma_min_m_rad,
        e.residual_m,
        e.mirror_rad,
        e.converged,
        [list(b) for b in e.branches_rpy_rad],
    ]


def _fk_row(r: Any) -> list[Any]:
    return [r.R.ravel().tolist(), r.iterations, r.converged, r.residual_m, r.sigma_min_m_rad, r.ambiguous]


def _cases() -> dict[str, tuple[int, Callable[[], list[Any]]]]:
    """name -> (calls per pass, one pass returning its answers)."""
    import numpy as np

    from mechanism.estimator import PoseEstimator
    from mechanism.geometry import Geometry
    from mechanism.kinematics import forward_kinematics, limb_lengths_m
    from mechanism.rotations import rot_x, rot_z, rpy_to_matrix

    g = Geometry.from_table2()
    cases: dict[str, tuple[int, Callable[[], list[Any]]]] = {}
    for name, Rs in _tracks().items():
        noise = np.random.default_rng(4).normal(0.0, SIGMA_L_M, (len(Rs), 3))
        lengths = (limb_lengths_m(g, Rs) + noise).tolist()

        def track(lengths: list[list[float]] = lengths) -> list[Any]:
            est = PoseEstimator(g)
            return [_estimate_row(est.update(m, [SIGMA_L_M] * 3)) for m in lengths]

        cases[name] = (len(lengths), track)
    t = np.arange(0.0, 5.0, 0.04)
    dolphin = rot_z(np.radians(90.0)) @ rot_x(np.radians(25.0) * np.sin(2 * np.pi * 0.2 * t))
    dolphin_lengths = limb_lengths_m(g, dolphin)

    def warm() -> list[Any]:
        out, R_prev = [], rot_z(np.radians(90.0))
        for m in dolphin_lengths:
            r = forward_kinematics(g, m, R_prev)
            out.append(_fk_row(r))
            R_prev = r.R
        return out

    cases["warm FK, dolphin flap at 25 Hz"] = (len(dolphin_lengths), warm)
    rng = np.random.default_rng(7)
    poses = rpy_to_matrix(rng.uniform(np.radians([-25, -25, -80]), np.radians([25, 25, 80]), (12, 3)))
    cold_lengths = limb_lengths_m(g, poses)

    def cold() -> list[Any]:
        return [_fk_row(forward_kinematics(g, m)) for m in cold_lengths]

    cases["cold FK, 12 poses"] = (len(cold_lengths), cold)
    return cases


def worker(root: str, repeat: int) -> None:
    sys.path.insert(0, root)
    import mechanism.estimator
    import mechanism.kinematics
    from onboard.compiled import compiled_modules

    out: dict[str, Any] = {
        "files": {m.__name__: m.__file__ for m in (mechanism.estimator, mechanism.kinematics)},
        "compiled": compiled_modules(),
        "answers": {},
        "us_per_call": {},
    }
    for name, (calls, one_pass) in _cases().items():
        out["answers"][name] = one_pass()
        best = math.inf
        for _ in range(repeat):
            t0 = time.thread_time()
            one_pass()
            best = min(best, time.thread_time() - t0)
        out["us_per_call"][name] = 1e6 * best / calls
    print(json.dumps(out))


# ----------------------------------------------------------------------------------------- compare


def _flat(x: Any) -> list[Any]:
    if isinstance(x, list):
        return [y for item in x for y in _flat(item)]
    return [x]


def compare(a: list[Any], b: list[Any]) -> tuple[bool, float]:
    """(every value identical, the largest absolute difference of the floats)."""
    fa, fb = _flat(a), _flat(b)
    if len(fa) != len(fb):
        return False, math.inf
    worst = 0.0
    for x, y in zip(fa, fb, strict=True):
        if isinstance(x, float) and isinstance(y, float):
            worst = max(worst, abs(x - y))
        elif x != y:
            return False, math.inf
    return fa == fb, worst


def run_worker(root: Path, repeat: int) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--worker", str(root), "--repeat", str(repeat)]
    done = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"compiled.py: the worker on {root} failed:\n{done.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    return result


# ------------------------------------------------------------------------------- in the service

_LOOP_FIGURES = {  # bench/loop.py's lines -> the figure's name
    "load": r"load average at start ([\d.]+), at end ([\d.]+)",
    "modules": r"^modules: (.*)$",
    "service %": r"the service itself\s+([\d.]+) %",
    "whole %": r"whole process\s+([\d.]+) %",
    "p99 ms": r"worst p99 jitter of the >= 10 Hz tasks: ([\d.]+) ms",
}
_TASK_ROW = re.compile(r"^  (\w+)\s+([\d.]+)\s+(\d+)\s+\d+%$", re.M)
_PART_ROW = re.compile(r"^  ((?:control|imu|any|events)[^%]*?)\s{2,}([\d.]+)\s+(\d+)\s+([\d.]+)$", re.M)


def run_loop(tree: Path, loop_args: list[str]) -> dict[str, Any]:
    """One run of ``tree``'s bench/loop.py --breakdown (it puts ``tree`` first on its path; what the
    tree lacks, the simulator for one, comes from the checkout); its figures."""
    cmd = [sys.executable, str(tree / "bench" / "loop.py"), *loop_args, "--breakdown"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"compiled.py: bench/loop.py failed on {tree}:\n{done.stderr[-3000:]}")
    out: dict[str, Any] = {}
    for name, pattern in _LOOP_FIGURES.items():
        m = re.search(pattern, done.stdout, re.M)
        if m is None:
            sys.exit(f"compiled.py: no {name!r} in bench/loop.py's output:\n{done.stdout[-3000:]}")
        out[name] = m.group(1) if name == "modules" else "-".join(m.groups())
    out["tasks us/run"] = {m.group(1): int(m.group(3)) for m in _TASK_ROW.finditer(done.stdout)}
    out["parts us/call"] = {m.group(1).strip(): int(m.group(3)) for m in _PART_ROW.finditer(done.stdout)}
    return out


def loop_mode(args: argparse.Namespace, into: Path) -> None:
    build_dir = into / "build-compiled"
    build_dir.mkdir()
    print(f"building setup.py's compiled modules in {build_dir} ...", flush=True)
    print(f"  built in {build(build_dir):.1f} s")
    baseline = ("pure", ROOT)
    if args.against:
        against_dir = into / "build-against"
        against_dir.mkdir()
        modules = [m.strip() for m in args.against.split(",") if m.strip()]
        print(f"building {', '.join(modules)} in {against_dir} ...", flush=True)
        print(f"  built in {build(against_dir, modules):.1f} s")
        baseline = ("against", against_dir)
    builds = [baseline, ("compiled", build_dir)]
    for _, tree in builds[1 if baseline[0] == "pure" else 0 :]:
        shutil.copytree(ROOT / "bench", tree / "bench", ignore=shutil.ignore_patterns("__pycache__"))
    loop_args = shlex.split(args.loop_args)
    runs: list[tuple[str, dict[str, Any]]] = []
    for k in range(args.loop):
        for label, tree in builds:
            r = run_loop(tree, loop_args)
            runs.append((label, r))
            print(f"pair {k + 1} {label:>8}: {r['modules']}", flush=True)
    tasks = ["control", "imu"]
    parts = sorted(
        {p for _, r in runs for p in r["parts us/call"]}, key=lambda p: -runs[0][1]["parts us/call"].get(p, 0)
    )
    print(f"\nbench/loop.py {' '.join(loop_args)} --breakdown, alternating ({len(runs)} runs)")
    head = ["run", "load", "service %", "whole %", "p99 ms", *(f"{t} us/run" for t in tasks), *parts]
    print(" | ".join(head))
    for i, (label, r) in enumerate(runs):
        cells = [f"{i // 2 + 1} {label}", r["load"], r["service %"], r["whole %"], r["p99 ms"]]
        cells += [str(r["tasks us/run"].get(t, "-")) for t in tasks]
        cells += [str(r["parts us/call"].get(p, "not timed")) for p in parts]
        print(" | ".join(cells))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="pure/compiled worker pairs, alternating")
    ap.add_argument("--repeat", type=int, default=3, help="timed passes per case in each worker (best kept)")
    ap.add_argument("--keep", metavar="DIR", default=None, help="build in DIR (empty or new) and keep it")
    ap.add_argument("--worker", metavar="ROOT", default=None, help=argparse.SUPPRESS)
    ap.add_argument(
        "--loop", type=int, default=0, metavar="PAIRS", help="run bench/loop.py on the builds instead"
    )
    ap.add_argument(
        "--against", default="", help="--loop's baseline: a build of these setup.py paths (not pure)"
    )
    ap.add_argument("--loop-args", default="--seconds 10 --fifo 10", help="bench/loop.py's arguments")
    args = ap.parse_args()
    if args.worker is not None:
        worker(args.worker, args.repeat)
        return
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="bauv-compiled-")
    into = Path(args.keep if args.keep else tmp.name)  # type: ignore[union-attr]  # tmp is set without --keep
    into.mkdir(parents=True, exist_ok=True)
    if args.loop:
        print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
        try:
            loop_mode(args, into)
        finally:
            if tmp is not None:
                tmp.cleanup()
        return
    try:
        print(f"load average {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)")
        print(f"building setup.py's compiled modules in {into} ...", flush=True)
        print(f"  built in {build(into):.1f} s")
        runs: list[tuple[dict[str, Any], dict[str, Any]]] = []
        for _ in range(args.rounds):
            runs.append((run_worker(ROOT, args.repeat), run_worker(into, args.repeat)))
        pure, comp = runs[0]
        for label, r in (("pure", pure), ("compiled", comp)):
            files = ", ".join(f"{n} from {Path(f).name}" for n, f in r["files"].items())
            print(f"{label:>8}: {files}; compiled modules: {r['compiled'] or 'none'}")
        if pure["compiled"] or not comp["compiled"]:
            sys.exit("compiled.py: the workers did not load what they should (see above)")
        print(f"\n{'case':<50}{'same floats':>12}{'max |diff|':>12}")
        for name, answers in pure["answers"].items():
            same, worst = compare(answers, comp["answers"][name])
            print(f"  {name:<48}{'yes' if same else 'NO':>12}{worst:>12.1e}")
        print(
            f"\nthread CPU per call (us), best of {args.repeat} passes; load average {os.getloadavg()[0]:.2f}"
        )
        header = "".join(f"{f'round {k + 1}: pure -> compiled':>34}" for k in range(len(runs)))
        print(f"{'case':<50}{header}")
        for name in pure["us_per_call"]:
            cells = ""
            for p, c in runs:
                a, b = p["us_per_call"][name], c["us_per_call"][name]
                cells += f"{f'{a:.1f} -> {b:.1f} ({b / a:.2f}x)':>34}"
            print(f"  {name:<48}{cells}")
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main()
