"""Helpers for tests of modules that may run compiled (the optional build, docs/architecture.md "The
optional compiled build"): a compiled module keeps no docstrings, so its examples run from its source."""

from __future__ import annotations

import importlib.util
import sys
import types
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path

import pytest


def with_examples(module: types.ModuleType, monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    """The module, or when it runs compiled, a copy run from its .py source beside it (for doctest)."""
    if not str(module.__file__).endswith(tuple(EXTENSION_SUFFIXES)):
        return module
    alias = "_source_" + module.__name__.replace(".", "_")
    path = Path(str(module.__file__)).parent / (module.__name__.rpartition(".")[2] + ".py")
    spec = importlib.util.spec_from_file_location(alias, path)
    assert spec is not None and spec.loader is not None, path
    source = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, alias, source)  # dataclasses look their module up while defined
    spec.loader.exec_module(source)
    return source
