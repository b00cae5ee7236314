"""The project's build backend: setuptools' own, with mypy added to the build requirements only when the
optional compiled build is asked for (``BAUV_COMPILE=1``, see setup.py and docs/architecture.md, "The
optional compiled build"). A plain ``pip install .`` needs setuptools alone, as before.

pyproject.toml names this module with ``backend-path`` (an in-tree backend, PEP 517): the build front
end (pip) calls these hooks in its isolated build environment, installs what ``get_requires_for_build_*``
returns, then builds.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403 - every other hook is setuptools' own

COMPILE_REQUIRES = ["mypy>=1.10"]  # mypyc is part of mypy (the version the project's checks use)

_Settings = dict[str, str | list[str]] | None


def _requires(hook: Callable[[_Settings], list[str]], config_settings: _Settings) -> list[str]:
    """setuptools' answer (it runs setup.py, here without the compile: mypyc is not installed yet),
    plus mypy when compiling."""
    flag = os.environ.pop("BAUV_COMPILE", None)
    try:
        requires = list(hook(config_settings))
    finally:
        if flag is not None:
            os.environ["BAUV_COMPILE"] = flag
    return [*requires, *COMPILE_REQUIRES] if flag == "1" else requires


def get_requires_for_build_wheel(config_settings: _Settings = None) -> list[str]:
    return _requires(_setuptools.get_requires_for_build_wheel, config_settings)


def get_requires_for_build_editable(config_settings: _Settings = None) -> list[str]:
    return _requires(_setuptools.get_requires_for_build_editable, config_settings)
