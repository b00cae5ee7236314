"""The optional compiled build (docs/architecture.md, "The optional compiled build").

Everything about the package is in pyproject.toml; this file only adds C extensions when asked:

    BAUV_COMPILE=1 pip install .        (or pip install -e .)

compiles the modules in COMPILED with mypyc (part of mypy, which the build backend then adds to the
build requirements: build_backend/backend.py) into C extensions, installed beside their .py sources;
Python loads a module's extension in preference to its source. It needs a C compiler and the Python
headers (Debian: gcc and python3-dev). Without BAUV_COMPILE (or with 0) the install is pure Python, as
CI's is. A compile that was asked for and fails stops the install with the reason: nothing falls back
to pure Python silently. The running program says which modules it runs compiled (``info.compiled``,
the start-up log, bench/loop.py), from what is loaded, not from this list.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

# The fin estimator's update and the scalar kinematics it calls (the service's largest single part):
# float arithmetic on lists, which mypyc turns into C doubles. Only modules whose tests do not replace
# their attributes (a compiled module's functions cannot be monkeypatched).
# Measured and left out (docs/performance.md, "Session 5 changes"): drivers/bno055.py, drivers/ads1115.py
# and onboard/failsafes.py compile (ads1115.py needs lean_check_every typed object to refuse 1.5 with its
# own ValueError) and pass their tests, but gain nothing measurable in the service; onboard/telemetry.py
# is not the same program (mypyc reads float | int as float: stamp(2) would give 2.0).
COMPILED = ["mechanism/kinematics.py", "mechanism/estimator.py"]
# No fused multiply-add: each product and sum rounded as CPython rounds it, so the compiled modules
# give the same floats as the source (gcc contracts a * b + c by default where the CPU has FMA: aarch64).
EXTRA_COMPILE_ARGS = ["-ffp-contract=off"]


def _fail(why: str) -> None:
    sys.exit(
        f"BAUV_COMPILE=1: the compiled build failed: {why}\n"
        "It needs a C compiler and the Python headers (Debian: apt-get install gcc python3-dev) and mypy "
        "(the build backend installs it). Without BAUV_COMPILE the install is pure Python."
    )


class CompiledBuildExt(build_ext):
    """setuptools' build_ext, failing with one clear message when a compile was asked for and fails."""

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # noqa: BLE001 - compiler missing, headers missing, a C error: all fatal
            _fail(f"{type(exc).__name__}: {exc}")


def _ext_modules() -> list[Any]:
    flag = os.environ.get("BAUV_COMPILE", "")
    if flag in ("", "0"):
        return []
    if flag != "1":
        sys.exit(f"BAUV_COMPILE={flag!r}: use 1 for the compiled build, 0 or nothing for pure Python")
    try:
        from mypyc.build import mypycify
    except ImportError as exc:
        _fail(f"mypyc cannot be imported ({exc})")
    try:
        extensions: list[Any] = mypycify(COMPILED, opt_level="3", group_name="bauv_compiled")
    except SystemExit as exc:  # mypyc exits on a type error in the sources, after printing it
        _fail(f"mypyc rejected the sources (exit status {exc.code}; its messages are above)")
    for ext in extensions:
        ext.extra_compile_args = [*ext.extra_compile_args, *EXTRA_COMPILE_ARGS]
    return extensions


setup(ext_modules=_ext_modules(), cmdclass={"build_ext": CompiledBuildExt})
