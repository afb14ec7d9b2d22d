"""Why followers are out of their slots (world.metrics.out_of_slot_reasons), on a hand-placed swarm."""

import math

import numpy as np

from agent.wire import LEADER, LEFT, S2_AVOID, S3_FORM
from world.metrics import OUT_OF_SLOT_REASONS, out_of_slot_reasons, sample

L_D = 6.0
PHI_D = math.pi - math.radians(50.0)  # the left slot: 130 deg off the target's heading
NORTH = math.pi / 2


def slot_behind(pose: tuple, side: int = 1) -> tuple:
    """The pose l_d behind-left (side 1) of a north-facing pose at phi_d in its frame."""
    x, y, h = pose
    return (x + L_D * math.cos(h + side * PHI_D), y + L_D * math.sin(h + side * PHI_D), h)


def test_each_follower_out_of_slot_gets_the_first_reason_that_applies():
    """0 leads; 1 sits in its slot; 2 is 3 m ahead of the leader; 3 has no target; 4 and 5 both follow 1:
    4 is in the slot, so 5 shares a target; 6 follows 4 from 20 m off; 7 follows 3, whose chain is cut;
    8 is dead and its follower 9, in the slot, is cut off too."""
    leader = (0.0, 0.0, NORTH)
    one = slot_behind(leader)
    four = slot_behind(one)
    poses = [leader, one, (0.0, 3.0, NORTH), (-40.0, -40.0, NORTH), four, (four[0] + 3, four[1], NORTH),
             (four[0] - 20, four[1], NORTH), slot_behind((-40.0, -40.0, NORTH)), (30.0, -30.0, NORTH),
             slot_behind((30.0, -30.0, NORTH))]
    pose = np.array(poses)
    targets = np.array([-1, 0, 0, -1, 1, 1, 4, 3, 0, 8])
    roles = np.array([LEADER] + [LEFT] * 9)
    states = np.full(10, S3_FORM)
    states[5] = S2_AVOID
    alive = np.ones(10, bool)
    alive[8] = False
    got = out_of_slot_reasons(pose, alive, states, roles, targets, 0, L_D, PHI_D)
    assert got == {"ahead_of_leader": 1, "cut_off": 3, "shared_target": 1, "on_the_way": 1}
    assert set(got) == set(OUT_OF_SLOT_REASONS)
    smp = sample(pose, alive, states, roles, targets, 0, L_D, PHI_D)
    assert smp.in_slot == 2 and sum(got.values()) == smp.followers - smp.in_slot  # every other live follower


def test_a_formed_swarm_has_nobody_out_of_slot():
    leader = (5.0, 5.0, NORTH)
    pose = np.array([leader, slot_behind(leader), slot_behind(leader, -1)])
    roles = np.array([LEADER, LEFT, 2])
    got = out_of_slot_reasons(pose, np.ones(3, bool), np.full(3, S3_FORM), roles, np.array([-1, 0, 0]), 0, L_D,
                              PHI_D)
    assert got == dict.fromkeys(OUT_OF_SLOT_REASONS, 0)
