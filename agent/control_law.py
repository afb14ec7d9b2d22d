"""The l-phi leader-follower law, paper Eqs. (9)-(11) (after Desai, Ostrowski, Kumar 2001).

phi is the bearing of the follower's control point in its target's frame; theta is
phi plus the heading error (target heading minus follower heading), as in Eq. (9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.geometry import rotate, wrap_angle


@dataclass(frozen=True)
class Relative:
    """The follower as seen from its target (what Eq. 9 calls l, phi, theta)."""

    range_m: float  # l: target to the follower's control point
    phi_rad: float  # bearing of that point in the target's frame
    theta_rad: float  # phi + heading error


def relative_to_target(
    target_range_m: float, target_bearing_rad: float, heading_error_rad: float, offset_d_m: float
) -> Relative:
    """From the follower's own (range, bearing) of the target and the heading error
    (target heading - own heading, from the target's broadcast and own compass)."""
    # target -> control point, in the follower's frame
    x = -target_range_m * math.cos(target_bearing_rad) + offset_d_m
    y = -target_range_m * math.sin(target_bearing_rad)
    # the same vector in the target's frame
    xt, yt = rotate(x, y, -heading_error_rad)
    phi = math.atan2(yt, xt)
    return Relative(math.hypot(xt, yt), phi, float(wrap_angle(phi + heading_error_rad)))


def l_phi_command(
    rel: Relative,
    desired_range_m: float,
    desired_phi_rad: float,
    target_v_mps: float,
    target_omega_radps: float,
    k_l: float,
    k_phi: float,
    offset_d_m: float,
    law: str = "solved",
) -> tuple[float, float]:
    """(v, omega) making l and phi follow Eq. (10); unclipped.

    "solved" inverts Eq. (9) exactly: the 2x2 system has determinant d, so no division
    by cos(theta) is needed and nothing is singular for d > 0. It equals Desai's form
    wherever that is defined. "paper" evaluates Eq. (11) as printed, with
    p = v_l cos(phi) + k_l (l_d - l) / cos(theta) (only the second term divided).
    """
    l, phi, theta = rel.range_m, rel.phi_rad, rel.theta_rad
    # right-hand sides of Eq. (9) = Eq. (10)
    a = k_l * (desired_range_m - l) + target_v_mps * math.cos(phi)
    b = k_phi * l * wrap_angle(desired_phi_rad - phi) - target_v_mps * math.sin(phi) + l * target_omega_radps
    if law == "solved":
        v = a * math.cos(theta) - b * math.sin(theta)
        omega = (a * math.sin(theta) + b * math.cos(theta)) / offset_d_m
        return v, omega
    cos_t = math.cos(theta)
    cos_t = math.copysign(max(abs(cos_t), 1e-3), cos_t)  # the printed law divides by it
    p = target_v_mps * math.cos(phi) + k_l * (desired_range_m - l) / cos_t
    omega = cos_t / offset_d_m * (k_phi * l * wrap_angle(desired_phi_rad - phi) - target_v_mps * math.sin(phi)
                                  + l * target_omega_radps + p * math.sin(theta))
    v = p - offset_d_m * omega * math.tan(theta)
    return v, omega
