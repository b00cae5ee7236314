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
"""

from __future__ import annotations

import argparse
import json
import math
import os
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


def build(into: Path) -> float:
    """Copy the sources and setup.py into ``into`` and compile there in place; the build's seconds."""
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, into / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    shutil.copy(ROOT / "setup.py", into / "setup.py")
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="pure/compiled worker pairs, alternating")
    ap.add_argument("--repeat", type=int, default=3, help="timed passes per case in each worker (best kept)")
    ap.add_argument("--keep", metavar="DIR", default=None, help="build in DIR (empty or new) and keep it")
    ap.add_argument("--worker", metavar="ROOT", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        worker(args.worker, args.repeat)
        return
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="bauv-compiled-")
    into = Path(args.keep if args.keep else tmp.name)  # type: ignore[union-attr]  # tmp is set without --keep
    into.mkdir(parents=True, exist_ok=True)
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
