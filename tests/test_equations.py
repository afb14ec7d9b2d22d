"""Each of the paper's equations against a value worked by hand."""

import math

import numpy as np
import pytest

from agent.avoidance import avoidance_command, choose_sector, sector_density, smoothed_density, smoothing_weights
from agent.control_law import l_phi_command, relative_to_target
from agent.controller import I1_NOBODY, I2_TOO_CLOSE, I3_OTHERS, fsm_input
from agent.geometry import bearing_rad, in_field_of_view, wrap_angle
from agent.params import ControllerParams, check_params, safety_coefficient
from world.physics import integrate

P = ControllerParams()


def test_eq1_integration_hand_values():
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, math.pi / 2]])
    out = integrate(pose, np.array([1.0, 2.0]), np.array([0.5, -1.0]), 0.1)
    # x += v cos(a) T, y += v sin(a) T, a += w T, with a from the start of the tick
    assert out[0] == pytest.approx([0.1, 0.0, 0.05])
    assert out[1] == pytest.approx([1.0, 2.2, math.pi / 2 - 0.1])


def test_eq5_bearing_and_field_of_view():
    # heading north; a point due east is at -90 deg (right), one south-west at +135 deg (blind zone)
    assert bearing_rad((0, 0), math.pi / 2, (1, 0)) == pytest.approx(-math.pi / 2)
    b = bearing_rad((0, 0), math.pi / 2, (-1, -1))
    assert b == pytest.approx(math.radians(135))
    assert not in_field_of_view(b, math.radians(250))
    assert in_field_of_view(math.radians(124.9), math.radians(250))
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def _follower_at(target_xy, target_heading, follower_xy, follower_heading, d):
    """(range, bearing) of the target seen by the follower, and the heading error."""
    dx, dy = target_xy[0] - follower_xy[0], target_xy[1] - follower_xy[1]
    return math.hypot(dx, dy), wrap_angle(math.atan2(dy, dx) - follower_heading), target_heading - follower_heading


def test_eq11_fixed_point_at_slot_behind_straight_target():
    """A follower exactly at its slot behind a straight-moving target gets v = v_l, omega = 0."""
    phi_d = P.desired_bearing_rad(1)  # left part: 130 deg in the target's frame
    d = P.offset_d_m
    # control point at l_d, phi_d from a target at the origin heading 0.4 rad
    a = 0.4
    cp = (P.desired_distance_m * math.cos(a + phi_d), P.desired_distance_m * math.sin(a + phi_d))
    centre = (cp[0] - d * math.cos(a), cp[1] - d * math.sin(a))
    rng, brg, err = _follower_at((0, 0), a, centre, a, d)
    rel = relative_to_target(rng, brg, err, d)
    assert rel.range_m == pytest.approx(P.desired_distance_m)
    assert rel.phi_rad == pytest.approx(phi_d)
    v, w = l_phi_command(rel, P.desired_distance_m, phi_d, 1.0, 0.0, 0.5, 0.5, d, "solved")
    assert v == pytest.approx(1.0) and w == pytest.approx(0.0, abs=1e-12)
    # Eq. (11) as printed (p = v_l cos(phi), nothing divided) loses the fixed point: the typo matters
    v, w = l_phi_command(rel, P.desired_distance_m, phi_d, 1.0, 0.0, 0.5, 0.5, d, "paper")
    p = math.cos(phi_d)  # v_l cos(phi) with v_l = 1 and l = l_d
    w_expected = math.cos(phi_d) / d * (-math.sin(phi_d) + p * math.sin(phi_d))
    assert w == pytest.approx(w_expected) and abs(w) > 0.1
    assert v == pytest.approx(p - d * w_expected * math.tan(phi_d))


def test_eq11_hand_value_too_far_behind_and_the_printed_typo():
    """Directly behind (phi = theta = pi), 1 m too far: Eq. (9)=(10) solved gives v = v_l + k_l * 1 = 1.5.
    The law as printed divides only k_l (l_d - l) by cos(theta) and gives v = -1 + 0.5 = -0.5: it backs off."""
    from agent.control_law import Relative

    rel = Relative(7.0, math.pi, math.pi)
    v, w = l_phi_command(rel, 6.0, math.pi, 1.0, 0.0, 0.5, 0.5, 0.3, "solved")
    assert v == pytest.approx(1.5) and w == pytest.approx(0.0, abs=1e-12)
    v, w = l_phi_command(rel, 6.0, math.pi, 1.0, 0.0, 0.5, 0.5, 0.3, "paper")
    assert v == pytest.approx(-0.5) and w == pytest.approx(0.0, abs=1e-12)


def test_eq11_solved_law_satisfies_eq9_eq10():
    """Plug the command back into Eq. (9): it must give the rates Eq. (10) asks for."""
    from agent.control_law import Relative

    rel = Relative(8.0, 2.0, 2.3)
    k_l, k_phi, d, vl, wl, l_d, phi_d = 0.5, 0.7, 0.3, 1.0, 0.05, 6.0, 2.27
    v, w = l_phi_command(rel, l_d, phi_d, vl, wl, k_l, k_phi, d, "solved")
    dl = v * math.cos(rel.theta_rad) - vl * math.cos(rel.phi_rad) + d * w * math.sin(rel.theta_rad)
    dphi = (vl * math.sin(rel.phi_rad) - v * math.sin(rel.theta_rad) + d * w * math.cos(rel.theta_rad)
            - rel.range_m * wl) / rel.range_m
    assert dl == pytest.approx(k_l * (l_d - rel.range_m))
    assert dphi == pytest.approx(k_phi * (phi_d - rel.phi_rad))


def test_eq14_to_17_sector_choice_hand_values():
    rangers = np.full(9, 10.0)
    rangers[4] = 2.5  # straight ahead, half the safe distance
    f = sector_density(rangers, 5.0)
    assert f[4] == pytest.approx(0.25) and f[0] == 0.0  # Eq. 15: (1 - 2.5/5)^2
    assert smoothing_weights(1) == pytest.approx([0.25, 0.5, 0.25])  # Eq. 16
    rho = smoothed_density(rangers, 5.0, 1)  # Eq. 14
    assert rho[3:6] == pytest.approx([0.0625, 0.125, 0.0625])
    assert rho[[0, 1, 2, 6, 7, 8]] == pytest.approx(0.0)
    # Eq. 17: minimisers {-4,-3,-2,2,3,4}; closest to target 1 is 2, to target -3 is -3
    assert choose_sector(rho, 1) == 2
    assert choose_sector(rho, -3) == -3
    # a unique minimum wins whatever the target
    rangers2 = np.full(9, 1.0)
    rangers2[0] = 10.0
    assert choose_sector(smoothed_density(rangers2, 5.0, 1), 4) == -4


def test_eq17_tie_goes_to_the_more_open_side_given_the_readings():
    """A block 4 m dead ahead whose right side reads 5.5 m, the left 10 m: f = 0.04 ahead only, so rho
    is 0.01 at +-1 and 0 from |k| = 2 out. Sectors -2 and 2 tie for the target 0: the bare rule takes the
    right one, the readings (22 m on the right against 40 m on the left) the left one."""
    rangers = np.array([5.5, 5.5, 5.5, 5.5, 4.0, 10.0, 10.0, 10.0, 10.0])
    rho = smoothed_density(rangers, 5.0, 1)
    assert rho[3:6] == pytest.approx([0.01, 0.02, 0.01])
    assert choose_sector(rho, 0) == -2
    assert choose_sector(rho, 0, rangers_m=rangers) == 2
    assert choose_sector(rho, 0, rangers_m=rangers[::-1]) == -2  # mirrored: open on the right
    assert choose_sector(rho, 0, rangers_m=np.full(9, 7.0)) == -2  # even: right, as without readings
    assert choose_sector(rho, 0, side=-1, rangers_m=rangers) == -2  # a held side still wins


def test_eq19_eq20_speeds():
    rangers = np.full(9, 10.0)
    rangers[4] = 2.5
    step = P.ranger_step_rad
    v, w, k = avoidance_command(rangers, 1, 5.0, 1, step, 2.0, 1.0)
    assert k == 2
    assert w == pytest.approx(min(1.0, 2 * step))  # turn toward the sector, limited by omega_max
    assert v == pytest.approx(2.0 * 1.0 * math.cos(2 * step))  # clear sector: full cap times cos(k_s beta)
    # a sector behind the shoulder: turn in place, never a negative speed
    rangers3 = np.full(9, 0.5)
    rangers3[8] = 10.0
    v3, w3, k3 = avoidance_command(rangers3, 0, 5.0, 1, step, 2.0, 1.0)
    assert k3 == 4 and v3 == 0.0 and w3 == 1.0


def test_eq18_safety_coefficient():
    assert safety_coefficient(P) == pytest.approx(5.0 / (2.0 / 1.0 + 2.0 * 0.1))
    from dataclasses import replace

    bad = replace(P, v_max_mps=3.0, omega_max_radps=0.5)  # 5 / (6 + 0.3) < 1
    assert any("Eq. (18)" in p for p in check_params(bad))
    assert check_params(P) == []


def test_eq6_fsm_priority():
    near = np.full(9, 10.0)
    near[3] = 4.9
    assert fsm_input(near, 0, 5.0) == I2_TOO_CLOSE  # I2 beats I1
    assert fsm_input(np.full(9, 10.0), 0, 5.0) == I1_NOBODY
    assert fsm_input(np.full(9, 10.0), 2, 5.0) == I3_OTHERS


def test_ranger_centres_span_the_field_of_view():
    c = np.degrees(P.ranger_centers_rad)
    assert len(c) == 9
    assert c[0] - 15 == pytest.approx(-125) and c[-1] + 15 == pytest.approx(125)
