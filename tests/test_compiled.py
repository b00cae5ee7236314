"""The optional compiled build (setup.py; docs/architecture.md, "The optional compiled build"): the program
says which of its modules run compiled, and compiled modules give the pure-Python source's answers.

CI installs pure Python, so the equivalence test is skipped there (nothing compiled to compare with);
``bench/compiled.py`` builds the compiled modules in a temporary directory and compares them with the
sources on more cases, with their timings. With a compiled install (``BAUV_COMPILE=1 pip install -e .``)
the test compares the loaded extensions with fresh copies of the sources on the estimator's and the
forward kinematics' cases.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import sys
import types
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import mechanism.estimator
import mechanism.kinematics
from mechanism.geometry import Geometry
from mechanism.rotations import rot_x, rot_z, rpy_to_matrix
from onboard.compiled import PACKAGES, compiled_modules, describe

SIGMA_L_M = 8.4e-6  # the default wiper noise as a length (tests/test_fin_estimate.py)


def _is_extension(module: types.ModuleType) -> bool:
    return str(getattr(module, "__file__", "")).endswith(tuple(EXTENSION_SUFFIXES))


COMPILED_HERE = [m.__name__ for m in (mechanism.estimator, mechanism.kinematics) if _is_extension(m)]


def test_compiled_modules_names_the_projects_extensions_and_nothing_else(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    suffix = EXTENSION_SUFFIXES[0]
    ours = types.ModuleType("mechanism._an_extension")
    ours.__file__ = f"/site-packages/mechanism/_an_extension{suffix}"
    theirs = types.ModuleType("elsewhere._an_extension")
    theirs.__file__ = f"/site-packages/elsewhere/_an_extension{suffix}"
    monkeypatch.setitem(sys.modules, ours.__name__, ours)
    monkeypatch.setitem(sys.modules, theirs.__name__, theirs)
    names = compiled_modules()
    assert "mechanism._an_extension" in names and "elsewhere._an_extension" not in names
    others = [
        n for n, m in list(sys.modules.items()) if _is_extension(m) and n.partition(".")[0] not in PACKAGES
    ]
    assert others and not set(others) & set(names)  # numpy's own extensions, for one: not ours
    # the estimator is reported as it was loaded: compiled only when its module is an extension
    assert ("mechanism.estimator" in names) == _is_extension(mechanism.estimator)
    assert "onboard.compiled" not in names and names == sorted(names)
    assert describe([]) == "pure Python (no compiled modules)"
    assert describe(["mechanism.estimator", "mechanism.kinematics"]) == (
        "compiled: mechanism.estimator, mechanism.kinematics"
    )


# ----------------------------------------------------- with a compiled install: the sources' answers


def _source_copy(name: str, monkeypatch: pytest.MonkeyPatch, deps: dict[str, types.ModuleType]) -> Any:
    """Module ``name`` executed from its .py source under a private name, importing ``deps`` (name ->
    module) instead of the loaded modules of those names while it runs its imports."""
    package = importlib.import_module(name.rpartition(".")[0])
    path = Path(next(iter(package.__path__))) / (name.rpartition(".")[2] + ".py")
    alias = "_source_" + name.replace(".", "_")
    spec = importlib.util.spec_from_file_location(alias, path)
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, alias, module)  # dataclasses look their module up while defined
    with monkeypatch.context() as during:
        for dep, replacement in deps.items():
            during.setitem(sys.modules, dep, replacement)
        spec.loader.exec_module(module)
    return module


def _estimates(est_module: Any, g: Geometry, Rs: np.ndarray, kin: Any) -> list[Any]:
    rng = np.random.default_rng(4)
    est = est_module.PoseEstimator(g)
    out: list[Any] = []
    for R in Rs:
        e = est.update(kin.limb_lengths_m(g, R) + rng.normal(0.0, SIGMA_L_M, 3), [SIGMA_L_M] * 3)
        out.append(
            (
                e.R.tolist(),
                e.rpy_rad,
                e.sigma_rad,
                e.unobservable,
                e.sigma_min_m_rad,
                e.residual_m,
                e.mirror_rad,
                e.converged,
                e.branches_rpy_rad,
            )
        )
    return out


def _fk(kin: Any, g: Geometry, lengths: np.ndarray, seeds: list[Any]) -> list[Any]:
    out: list[Any] = []
    for m, seed in zip(lengths, seeds):
        r = kin.forward_kinematics(g, m, seed)
        out.append((r.R.tolist(), r.iterations, r.converged, r.residual_m, r.sigma_min_m_rad, r.ambiguous))
        out.append([a.tolist() for a in r.alternatives])
    return out


@pytest.mark.skipif(
    not COMPILED_HERE,
    reason="the pure-Python install (as CI's): nothing compiled to compare; bench/compiled.py builds and compares",
)
def test_the_compiled_estimator_and_kinematics_give_the_sources_answers(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    kin = _source_copy("mechanism.kinematics", monkeypatch, {})
    est = _source_copy("mechanism.estimator", monkeypatch, {"mechanism.kinematics": kin})
    assert not _is_extension(kin) and not _is_extension(est)
    g = Geometry.from_table2()
    t = np.arange(150) * 0.03
    ramp = np.clip(t / 3.0, 0.0, 1.0)
    tracks = {
        "neutral hold": np.tile(np.eye(3), (100, 1, 1)),
        "tuna flap": rot_z(math.radians(-18.0) * ramp)
        @ rot_x(math.radians(30.0) * np.sin(2 * np.pi * 0.18 * t) * ramp),
        "turn leaving the fold (mirror tracked)": rot_z(math.radians(90.0) * ramp),
    }
    for name, Rs in tracks.items():
        # the build turns fused multiply-adds off (setup.py): the same floats, not merely close ones
        assert _estimates(mechanism.estimator, g, Rs, mechanism.kinematics) == _estimates(est, g, Rs, kin), (
            name
        )
    poses = rpy_to_matrix(np.radians([[0, 0, 0], [10, -5, 30], [-25, 20, -80], [3, 2, 0]]))
    lengths = mechanism.kinematics.limb_lengths_m(g, poses)
    warm: list[Any] = [rot_z(0.02) @ R for R in poses]
    for seeds in (warm, [None] * len(poses)):
        assert _fk(mechanism.kinematics, g, lengths, seeds) == _fk(kin, g, lengths, seeds)
