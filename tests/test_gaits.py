"""Gaits: the formula, continuity of position and velocity across changes, actuator limits."""

import math

import numpy as np
import pytest

from mechanism.gaits import (
    FlapPose,
    GaitGenerator,
    GaitLimitError,
    GaitParams,
    GaitRates,
    check_gait,
    gait_limits,
    gait_matrix,
    judge_gait,
)
from mechanism.geometry import Geometry
from mechanism.kinematics import jacobian, limb_lengths_m, reachability, strokes_m
from mechanism.rotations import matrix_to_rpy, rot_x, rot_z
from mechanism.workspace import WorkspaceLimits, check_poses

D = math.radians
G = Geometry.from_table2()


def test_steady_gait_is_the_convention_formula():
    p = GaitParams(0.25, D(20), D(5), D(90))
    gen = GaitGenerator(p, 0.0)
    for t in (0.0, 0.7, 3.1, 11.9):
        expected = rot_z(p.plane_rad) @ rot_x(
            p.bias_rad + p.amplitude_rad * math.sin(2 * math.pi * p.frequency_hz * t)
        )
        np.testing.assert_allclose(gen.sample(t), expected, atol=1e-12)


def _series(gen, changes, t_end, dt=1e-3):
    out = []
    for t in np.arange(0.0, t_end, dt):
        for tc, params in changes:
            if abs(t - tc) < dt / 2:
                before = gen.state(t)
                gen.set_params(params, t)
                after = gen.state(t)
                assert after.flap_rad == pytest.approx(before.flap_rad, abs=1e-12)
                assert after.flap_rate_rad_s == pytest.approx(before.flap_rate_rad_s, abs=1e-12)
                assert after.plane_rad == pytest.approx(before.plane_rad, abs=1e-12)
                assert after.plane_rate_rad_s == pytest.approx(before.plane_rate_rad_s, abs=1e-12)
        s = gen.state(t)
        out.append((t, s.flap_rad, s.flap_rate_rad_s, s.plane_rad, s.plane_rate_rad_s))
    return np.array(out)


def test_changes_are_continuous_in_position_and_velocity_even_mid_transition():
    gen = GaitGenerator(GaitParams(0.3, D(20)), 0.0)
    changes = [
        (2.0, GaitParams(0.1, D(30), D(5), D(90))),  # frequency, amplitude, bias and plane at once
        (2.4, GaitParams(0.4, D(10), 0.0, 0.0)),
    ]  # reversal while the first change is under way
    s = _series(gen, changes, 8.0)
    dt = 1e-3
    # analytic rates agree with the numerical derivative everywhere (to dt x the acceleration step a
    # cubic segment has at its end), so the reported rates hide no step in position
    np.testing.assert_allclose(np.diff(s[:, 1]) / dt, 0.5 * (s[1:, 2] + s[:-1, 2]), atol=5e-4)
    np.testing.assert_allclose(np.diff(s[:, 3]) / dt, 0.5 * (s[1:, 4] + s[:-1, 4]), atol=5e-4)
    # velocities are continuous too: bounded acceleration, no jump at the change instants
    assert np.max(np.abs(np.diff(s[:, 2]))) < 0.01
    assert np.max(np.abs(np.diff(s[:, 4]))) < 0.01
    # and the target is reached
    assert gen.state(8.0).params == GaitParams(0.4, D(10), 0.0, 0.0)


def test_transitions_respect_the_rate_limits():
    rates = GaitRates(plane_rad_s=D(45), amplitude_rad_s=D(30))
    gen = GaitGenerator(GaitParams(0.0, 0.0), 0.0, rates=rates)
    gen.set_params(GaitParams(0.0, D(30), 0.0, D(90)), 0.0)
    s = _series(gen, [], 5.0)
    assert np.max(np.abs(s[:, 4])) <= D(45) * 1.0001
    assert s[-1, 3] == pytest.approx(D(90))


def test_sampling_before_the_last_change_is_refused():
    gen = GaitGenerator(GaitParams(0.2, D(10)), 0.0)
    gen.set_params(GaitParams(0.2, D(20)), 5.0)
    with pytest.raises(ValueError, match="before the last"):
        gen.sample(4.0)


def test_params_validation_and_payload_round_trip():
    p = GaitParams.from_dict({"frequency_hz": 0.2, "amplitude_rad": 0.5, "plane_rad": 1.0, "station": "s1"})
    assert p == GaitParams(0.2, 0.5, 0.0, 1.0) and GaitParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="frequency_hz"):
        GaitParams(-1.0, 0.1)
    with pytest.raises(ValueError, match="amplitude_rad"):
        GaitParams(0.1, float("nan"))
    with pytest.raises(ValueError, match="unknown"):
        GaitParams.from_dict({"frequency_hz": 0.2, "amplitude_rad": 0.5, "speed": 1})


def test_max_frequency_makes_the_fastest_limb_exactly_the_speed_limit():
    limits = gait_limits(G)  # the vehicle's defaults: 24 mm/s (L16-35 peak efficiency), 2 mm margins
    assert limits.speed_m_s == 0.024
    for plane in (0.0, D(90)):
        f = limits.max_frequency_hz(D(30), plane)
        t = np.linspace(0, 1 / f, 4001)
        lengths = limb_lengths_m(G, gait_matrix(D(30) * np.sin(2 * math.pi * f * t), plane))
        peak = np.max(np.abs(np.diff(lengths, axis=0))) / (t[1] - t[0])
        assert peak == pytest.approx(0.024, rel=2e-3)
    # tuna flap +-30 deg: 0.181 Hz at 24 mm/s, 0.242 Hz at the 32 mm/s no-load speed, 0.121 Hz at the
    # 16 mm/s peak-power point
    assert limits.max_frequency_hz(D(30)) == pytest.approx(0.1813, abs=5e-4)
    assert gait_limits(G, speed_m_s=0.032).max_frequency_hz(D(30)) == pytest.approx(0.2418, abs=5e-4)
    assert gait_limits(G, speed_m_s=0.016).max_frequency_hz(D(30)) == pytest.approx(0.1209, abs=5e-4)


def test_max_amplitude_is_the_edge_of_the_workspace():
    limits = gait_limits(G)
    for plane, expected_deg in ((0.0, 34.42), (D(90), 22.38)):
        a = limits.max_amplitude_rad(plane)
        assert math.degrees(a) == pytest.approx(expected_deg, abs=0.01)
        assert check_poses(G, limits.workspace, gait_matrix(np.linspace(-a, a, 101), plane)).ok.all()
        assert not check_poses(
            G, limits.workspace, gait_matrix(np.linspace(-a - D(0.2), a + D(0.2), 101), plane)
        ).ok.all()
    # without the 2 mm margins the strokes alone give the full travel's 37.8 / 25.9 deg
    bare = gait_limits(G, workspace=WorkspaceLimits(stroke_margin_m=0.0))
    assert math.degrees(bare.max_amplitude_rad(0.0)) == pytest.approx(37.82, abs=0.01)
    assert math.degrees(bare.max_amplitude_rad(D(90))) == pytest.approx(25.91, abs=0.01)
    assert reachability(G, gait_matrix(bare.max_amplitude_rad(D(90)), D(90))).reachable


def test_check_gait_reports_and_clamps():
    ok, reason, clamped = check_gait(GaitParams(1.0, D(40), 0.0, D(90)), G)
    assert not ok and "amplitude 40.0 deg exceeds the 22.4 deg the workspace allows" in reason
    assert "limb 2 stroke" in reason and "frequency 1.000 Hz" in reason
    limits = gait_limits(G)
    assert clamped.amplitude_rad <= limits.max_amplitude_rad(D(90))
    assert clamped.frequency_hz == pytest.approx(limits.max_frequency_hz(clamped.amplitude_rad, D(90)))
    ok, reason, same = check_gait(GaitParams(0.2, D(20)), G)
    assert ok and same == GaitParams(0.2, D(20)) and "20% duty cycle" in reason
    assert limits.max_burst_s(60.0) == pytest.approx(12.0)


def test_judge_gait_is_the_vehicle_answer():
    limits = gait_limits(G)
    # Exp. 1 at the paper's 0.2 Hz: refused by the limb speed, naming the limb and the excess
    v = judge_gait({"frequency_hz": 0.2, "amplitude_rad": D(30)}, limits)
    assert not v.accepted
    assert v.reason == (
        "gait refused: frequency 0.200 Hz exceeds 0.181 Hz at amplitude 30.0 deg "
        "(limb 2 speed 26.47 mm/s > 24.00 mm/s max by 2.47 mm/s)"
    )
    # Exp. 2's dolphin flap: refused by limb 2's stroke at +30 deg
    v = judge_gait({"frequency_hz": 0.1, "amplitude_rad": D(30), "plane_rad": D(90)}, limits)
    assert not v.accepted and v.reason.endswith(
        "(at flap 30.0 deg: limb 2 stroke 52.22 mm > 48.00 mm max (margin 2.0 mm) by 4.22 mm)"
    )
    v = judge_gait({"frequency_hz": 0.18, "amplitude_rad": D(30)}, limits)
    assert v.accepted and v.reason.startswith("within limits") and v.params == GaitParams(0.18, D(30))
    # a malformed request: the parameter's own error
    v = judge_gait({"frequency_hz": -1.0, "amplitude_rad": 0.1}, limits)
    assert not v.accepted and v.params is None and "frequency_hz" in v.reason


def test_ranges_end_accepted_and_are_refused_beyond():
    limits = gait_limits(G)
    r = limits.ranges(D(5))
    base = {"frequency_hz": 0.0, "amplitude_rad": 0.0, "bias_rad": 0.0, "plane_rad": 0.0}
    assert r["amplitude_rad"][1] == pytest.approx(D(34.417), abs=1e-4)
    for key in ("amplitude_rad", "bias_rad"):
        for end in r[key]:
            if end:
                assert judge_gait({**base, key: end}, limits).accepted, (key, end)
                assert not judge_gait({**base, key: end * 1.001}, limits).accepted, (key, end)
    assert r["plane_rad"] == [-1.5707, 1.5707]  # +-90 deg, the whole span a plane is searched over
    ref = r["frequency_reference_amplitude_rad"]
    f_hi = r["frequency_hz"][1]
    assert judge_gait({**base, "amplitude_rad": ref, "frequency_hz": f_hi}, limits).accepted
    assert not judge_gait({**base, "amplitude_rad": ref, "frequency_hz": f_hi * 1.001}, limits).accepted


def test_generator_refuses_or_clamps_requests_beyond_limits():
    gen = GaitGenerator(GaitParams(0.1, D(10)), 0.0, geometry=G)
    with pytest.raises(GaitLimitError, match="amplitude"):
        gen.set_params(GaitParams(0.1, D(60)), 1.0)
    assert gen.target == GaitParams(0.1, D(10))  # unchanged
    ok, reason, applied = gen.set_params(GaitParams(0.1, D(60)), 1.0, clamp=True)
    assert not ok and applied.amplitude_rad < D(38) and gen.target == applied


def test_gait_angular_velocity_matches_the_orientation_derivative():
    gen = GaitGenerator(GaitParams(0.2, D(20)), 0.0)
    gen.set_params(GaitParams(0.3, D(25), 0.0, D(60)), 1.0)
    t, h = 1.4, 1e-6
    W = (gen.sample(t + h) - gen.sample(t - h)) / (2 * h) @ gen.sample(t).T
    np.testing.assert_allclose(gen.omega_rad_s(t), [W[2, 1], W[0, 2], W[1, 0]], atol=1e-7)
    lim = jacobian(G, gen.sample(t)) @ gen.omega_rad_s(t)
    assert lim.shape == (3,)


def test_random_changes_never_overshoot_the_requests_and_stay_continuous():
    rng = np.random.default_rng(3)
    gen = GaitGenerator(GaitParams(0.2, D(10)), 0.0)
    asked = {"amplitude_rad": [D(10)], "bias_rad": [0.0], "plane_rad": [0.0], "frequency_hz": [0.2]}
    t, dt = 0.0, 0.01
    prev = gen.state(0.0)
    for _ in range(60):
        t_change = t + rng.uniform(0.05, 1.0)  # often mid-transition
        while t + dt < t_change:
            t += dt
            st = gen.state(t)
            p = st.params
            for name, values in asked.items():
                assert min(values) - 1e-3 <= getattr(p, name) <= max(values) + 1e-3, name
            assert abs(st.flap_rad - prev.flap_rad) < 0.05  # no step (max rate ~ 2 rad/s here)
            prev = st
        before = gen.state(t_change)
        params = GaitParams(
            rng.uniform(0, 0.4),
            rng.uniform(0, D(30)),
            rng.uniform(-D(10), D(10)),
            rng.choice([0.0, D(45), D(90)]),
        )
        if rng.random() < 0.3:
            params = gen.target  # repeated command
        gen.set_params(params, t_change)
        after = gen.state(t_change)
        assert after.flap_rad == pytest.approx(before.flap_rad, abs=1e-12)
        assert after.flap_rate_rad_s == pytest.approx(before.flap_rate_rad_s, abs=1e-9)
        for name in asked:
            asked[name].append(getattr(params, name))
        t = t_change
        prev = after


def test_a_repeated_request_keeps_the_running_transition():
    gen = GaitGenerator(GaitParams(0.2, 0.0), 0.0)
    gen.set_params(GaitParams(0.2, D(30)), 0.0)
    reference = GaitGenerator(GaitParams(0.2, 0.0), 0.0)
    reference.set_params(GaitParams(0.2, D(30)), 0.0)
    gen.set_params(GaitParams(0.2, D(30)), 0.9)  # resent mid-ramp
    for t in (0.9, 1.2, 1.5, 3.0):
        assert gen.state(t).flap_rad == pytest.approx(reference.state(t).flap_rad, abs=1e-12)


def test_the_vehicles_float_path_is_the_gait_matrix_through_ik_and_matrix_to_rpy():
    """What the control tick uses (GaitGenerator.angles, FlapPose) gives what the gait's matrix gives
    through numpy's IK and matrix_to_rpy, through transitions of every parameter (random changes at
    random instants, mid-transition included): the flap and plane the very same floats, the strokes and
    angles to the last bits (the same products summed in the same order)."""
    rng = np.random.default_rng(7)
    gen, pose = GaitGenerator(), FlapPose(G)
    t = 0.0
    for _ in range(30):
        gen.set_params(
            GaitParams(
                rng.uniform(0, 1), rng.uniform(0, D(35)), rng.uniform(-D(15), D(15)), rng.uniform(-2, 2)
            ),
            t,
        )
        for dt in rng.uniform(1e-3, 0.05, 40):
            t += float(dt)
            state = gen.state(t)
            flap, plane = gen.angles(t)
            assert (flap, plane) == (state.flap_rad, state.plane_rad)
            strokes, rpy = pose.strokes_and_rpy(flap, plane)
            R = gen.sample(t)
            np.testing.assert_allclose(strokes, strokes_m(G, R), rtol=0, atol=1e-15)
            np.testing.assert_allclose(rpy, matrix_to_rpy(R), rtol=0, atol=1e-15)
