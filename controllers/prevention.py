"""Rule-based collision prevention, the way PX4's Collision Prevention and the Crazyflie's
Multi-ranger demos keep a piloted drone off what its rangefinders see: each ray's reading d caps
the setpoint's speed toward the ray at the speed from which the drone still stops MARGIN short of
what the ray sees, braking at ACCEL after DELAY (PX4's CP_DIST, the horizontal acceleration limit,
CP_DELAY):

    v_max(d) = sqrt((ACCEL DELAY)^2 + 2 ACCEL max(d - MARGIN, 0)) - ACCEL DELAY,

and only the setpoint's component along the ray is cut, so that a command at a slant onto a wall
slides along it. A ray that reads its cut-off sees nothing and caps nothing. As flight by a flow
deck must, it also keeps the drone low enough for the deck to see the floor. The setpoint is then
what controllers/pd.py's TrackPD flies.
"""
import math

import numpy as np

import env as quadenv
from evaluate import SEEN

PREVENTION = {"margin": 1.1, "accel": 2.0, "delay": 0.7,   # m, m/s^2, s: searched on the training pilots
                                                          # (python -m real_room.filter_search)
              "ceiling": 3.5}   # m over the floor: the flow deck reads to 4 m, and flies blind above


def ray_directions(env):
    """Each rangefinder's pointing, a unit vector in the body frame (n, 3), in observation order:
    its site's +z axis, the third column of the site's rotation (quaternion w, x, y, z)."""
    m, out = env.model, []
    for name in quadenv.LAYOUTS[env.layout]:
        w, x, y, z = m.site_quat[m.site(name).id]
        out.append([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    return np.array(out)


def stopping_speed(d, k=PREVENTION):
    """m/s: the fastest approach to something d m away that still stops k["margin"] short of it."""
    a, tau = k["accel"], k["delay"]
    return math.sqrt((a * tau) ** 2 + 2 * a * max(d - k["margin"], 0.0)) - a * tau


def prevent(setpoint, ranges, directions, height, k=PREVENTION):
    """setpoint (3,) m/s (forward, left, up) with its speed toward each ray's obstacle capped:
    ranges (n,) m as the sensors report them, directions (n, 3) (ray_directions); and its climb
    capped below PREVENTION's ceiling, height m being the flow deck's (None: blind, no climb at
    all), as flow-deck flight keeps within the deck's reach; k: the filter's numbers. Two passes,
    since a cut along one ray can raise the speed toward another."""
    v = np.array(setpoint, float)
    v[2] = min(v[2], 0.0 if height is None else stopping_speed(k["margin"] + k["ceiling"] - height, k))
    for _ in range(2):
        for d, u in zip(ranges, directions):
            if d < SEEN:
                excess = v @ u - stopping_speed(d, k)
                if excess > 0:
                    v -= excess * u
    return v
