"""Which of the project's modules this process runs compiled: the optional mypyc build (setup.py,
docs/architecture.md "The optional compiled build") installs C extensions beside some modules' sources,
and Python loads an extension in preference to its source. The answer is read from the modules loaded,
not from the build's list, so it is true of what runs: ``info.compiled``, the start-up line and
bench/loop.py report it."""

from __future__ import annotations

import sys
from importlib.machinery import EXTENSION_SUFFIXES

# The project's top-level packages (pyproject.toml's [tool.setuptools.packages.find])
PACKAGES = frozenset(
    {"onboard", "station", "drivers", "sim", "protocol", "mechanism", "recording", "tether", "demo"}
)


def compiled_modules() -> list[str]:
    """The project's loaded modules that are C extensions, sorted; [] when all run as Python."""
    suffixes = tuple(EXTENSION_SUFFIXES)
    return sorted(
        name
        for name, module in list(sys.modules.items())
        if name.partition(".")[0] in PACKAGES
        and str(getattr(module, "__file__", None) or "").endswith(suffixes)
    )


def describe(modules: list[str]) -> str:
    """One phrase for a log line: ``pure Python`` or ``compiled: a, b``."""
    return "compiled: " + ", ".join(modules) if modules else "pure Python (no compiled modules)"
