"""Rotations: the convention R = Rz(yaw) Ry(pitch) Rx(roll), quaternions w-first, against scipy."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mechanism import rotations as rot
from tests.compiled_helpers import with_examples

RNG = np.random.default_rng(2235)


def test_axis_rotations_at_plus_minus_90_deg():
    h = math.pi / 2
    np.testing.assert_allclose(rot.rot_x(h), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(rot.rot_y(h), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(rot.rot_z(h), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rot.rot_z(-h) @ [1.0, 0, 0], [0, -1, 0], atol=1e-15)


def test_rpy_is_fixed_axis_xyz_product_and_matches_scipy():
    rpy = RNG.uniform(-math.pi, math.pi, (200, 3))
    rpy[:, 1] /= 2
    R = rot.rpy_to_matrix(rpy)
    explicit = rot.rot_z(rpy[:, 2]) @ rot.rot_y(rpy[:, 1]) @ rot.rot_x(rpy[:, 0])
    np.testing.assert_allclose(R, explicit, atol=1e-14)
    # scipy lower-case 'xyz' = extrinsic (fixed axes) x, then y, then z
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-14)


def test_printed_eq1_is_the_convention_with_roll_and_yaw_swapped():
    """Seed 001 eq. 1 as printed equals Rz(Phi) Ry(Theta) Rx(Psi): the text's symbols swapped."""
    phi, theta, psi = 0.3, -0.2, 0.7
    c, s = math.cos, math.sin
    printed = np.array(
        [
            [
                c(theta) * c(phi),
                s(psi) * s(theta) * c(phi) - c(psi) * s(phi),
                c(psi) * s(theta) * c(phi) + s(psi) * s(phi),
            ],
            [
                c(theta) * s(phi),
                s(psi) * s(theta) * s(phi) + c(psi) * c(phi),
                c(psi) * s(theta) * s(phi) - s(psi) * c(phi),
            ],
            [-s(theta), s(psi) * c(theta), c(psi) * c(theta)],
        ]
    )
    np.testing.assert_allclose(rot.rpy_to_matrix([psi, theta, phi]), printed, atol=1e-15)
    assert not np.allclose(rot.rpy_to_matrix([phi, theta, psi]), printed)


@pytest.mark.parametrize("shape", [(), (1,), (3, 1, 2, 1)])
def test_broadcasting_over_batch_shapes(shape):
    rpy = RNG.uniform(-1, 1, shape + (3,))
    R = rot.rpy_to_matrix(rpy)
    assert R.shape == shape + (3, 3)
    np.testing.assert_allclose(rot.matrix_to_rpy(R), rpy, atol=1e-12)
    q = rot.matrix_to_quat_wxyz(R)
    assert q.shape == shape + (4,)
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(q), R, atol=1e-12)


def test_matrix_to_rpy_at_gimbal_lock_rebuilds_the_matrix():
    R = rot.rpy_to_matrix([0.4, math.pi / 2, -0.3])
    rpy = rot.matrix_to_rpy(R)
    assert rpy[0] == 0.0
    np.testing.assert_allclose(rot.rpy_to_matrix(rpy), R, atol=1e-12)


def test_quaternions_w_first_match_scipy():
    R = Rotation.random(100, random_state=3)
    xyzw = R.as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.sign(wxyz[:, :1])
    np.testing.assert_allclose(rot.matrix_to_quat_wxyz(R.as_matrix()), wxyz, atol=1e-12)
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(wxyz), R.as_matrix(), atol=1e-12)
    rpy = R.as_euler("xyz")
    np.testing.assert_allclose(rot.rpy_to_quat_wxyz(rpy), wxyz, atol=1e-12)
    np.testing.assert_allclose(rot.quat_wxyz_to_rpy(wxyz), rpy, atol=1e-12)


def test_quaternion_of_90_deg_yaw():
    s = math.sqrt(0.5)
    np.testing.assert_allclose(rot.rpy_to_quat_wxyz([0, 0, math.pi / 2]), [s, 0, 0, s], atol=1e-15)


def test_bad_shapes_and_zero_quaternion_raise():
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3\)"):
        rot.rpy_to_matrix([1.0, 2.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        rot.matrix_to_rpy(np.eye(2))
    with pytest.raises(ValueError, match="non-zero"):
        rot.quat_wxyz_to_matrix([0, 0, 0, 0])


def test_euler_rate_matrix_gives_omega():
    rpy = np.array([0.3, -0.4, 1.1])
    rates = np.array([0.5, -0.2, 0.8])
    h = 1e-6
    R_dot = (rot.rpy_to_matrix(rpy + h * rates) - rot.rpy_to_matrix(rpy - h * rates)) / (2 * h)
    W = R_dot @ rot.rpy_to_matrix(rpy).T  # [omega]x in the fixed frame
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(rot.rpy_rates_to_omega_matrix(rpy) @ rates, omega, atol=1e-8)


def test_zyz_round_trip_and_degenerate_nutation():
    e = np.column_stack([RNG.uniform(-3, 3, 50), RNG.uniform(0.05, 3.0, 50), RNG.uniform(-3, 3, 50)])
    np.testing.assert_allclose(rot.matrix_to_zyz(rot.zyz_to_matrix(e)), e, atol=1e-12)
    np.testing.assert_allclose(rot.zyz_to_matrix(e), Rotation.from_euler("ZYZ", e).as_matrix(), atol=1e-12)
    for beta in (0.0, math.pi):
        R = rot.zyz_to_matrix([0.3, beta, 0.5])
        np.testing.assert_allclose(rot.zyz_to_matrix(rot.matrix_to_zyz(R)), R, atol=1e-12)


def test_rotation_vectors_and_cross():
    v = RNG.normal(size=(50, 3))
    np.testing.assert_allclose(rot.rotvec_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    small = v * 1e-9
    np.testing.assert_allclose(
        rot.rotvec_to_matrix(small), Rotation.from_rotvec(small).as_matrix(), atol=1e-15
    )
    w = v / np.linalg.norm(v, axis=1, keepdims=True) * 2.5
    np.testing.assert_allclose(rot.matrix_to_rotvec(rot.rotvec_to_matrix(w)), w, atol=1e-10)
    np.testing.assert_allclose(rot.cross(v, v[::-1]), np.cross(v, v[::-1]), atol=1e-15)
    np.testing.assert_allclose(rot.skew(v[0]) @ v[1], np.cross(v[0], v[1]), atol=1e-15)


def test_docstring_examples_run(monkeypatch: pytest.MonkeyPatch):
    import doctest

    import mechanism.kinematics

    for module in (rot, mechanism.kinematics):
        result = doctest.testmod(with_examples(module, monkeypatch))
        assert result.attempted > 0 and result.failed == 0


def test_docs_conventions_state_what_the_code_does():
    """docs/conventions.md's statements, each checked against mechanism.rotations."""

    doc = (Path(__file__).resolve().parents[1] / "docs" / "conventions.md").read_text()
    assert "R = Rz(yaw) · Ry(pitch) · Rx(roll)" in doc and "[w, x, y, z]" in doc
    assert "R = Rz(α)·Ry(β)·Rz(γ)" in doc
    # fixed axes: roll first about x_A, then pitch about the fixed y_A (not the rolled one)
    r, p = 0.4, -0.3
    np.testing.assert_allclose(rot.rpy_to_matrix([r, p, 0]), rot.rot_y(p) @ rot.rot_x(r), atol=1e-15)
    # ranges back from a matrix: pitch within +-90 deg, roll and yaw within (-180, 180]
    rpy = rot.matrix_to_rpy(rot.rpy_to_matrix(RNG.uniform(-4, 4, (500, 3))))
    assert np.all(np.abs(rpy[:, 1]) <= math.pi / 2) and np.all(np.abs(rpy[:, [0, 2]]) <= math.pi)
    locked = rot.matrix_to_rpy(rot.rpy_to_matrix([0.5, math.pi / 2, 0.2]))
    assert locked[0] == 0.0
    # omega = E(rpy) rates, in {A}: a pure yaw rate turns about e_z whatever the roll and pitch
    np.testing.assert_allclose(rot.rpy_rates_to_omega_matrix([0.3, 0.2, 0.1]) @ [0, 0, 1], [0, 0, 1])
    # ZYZ: beta is the tilt of the thrust axis R e_z from z, in [0, pi]
    zyz = rot.matrix_to_zyz(rot.zyz_to_matrix([1.0, 0.5, -0.7]))
    np.testing.assert_allclose(zyz, [1.0, 0.5, -0.7], atol=1e-12)
    assert math.acos(rot.zyz_to_matrix([1.0, 0.5, -0.7])[2, 2]) == pytest.approx(0.5)
    # rotation vectors: angle in [0, pi]
    assert np.linalg.norm(rot.matrix_to_rotvec(rot.rot_z(1.5 * math.pi))) == pytest.approx(math.pi / 2)
