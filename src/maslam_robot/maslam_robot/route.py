"""Closed-loop scripted driving: follow a route of way-points from the pose estimate.

Pure Python, no ROS. A scripted robot with ``commands`` replays fixed moves and turns
open-loop: its true path random-walks away from the script (about 0.5 m per 20 m with 5 %
distance noise, without bound), so after a few hundred rounds it meets landmarks at
distances the script never meant, at the edge of the sensor range or against a wall.
A real robot closes the loop: it steers for places, not for distances. A robot with a
``route`` (way-points ``w_0 .. w_{n-1}`` in its own frame, m) does that with its EKF
pose estimate ``(x, y, phi)`` each turn:

1. the current way-point ``w_i`` counts as reached when the estimate is within
   ``reach`` of it; then ``i`` advances (with ``repeat``, ``w_{n-1}`` is followed by
   ``w_0``; without it the route ends and the robot stays);
2. if the bearing to ``w_i`` differs from the estimated heading by more than
   ``turn_tolerance`` (rad), the command is TURN by that difference (wrapped to
   (-pi, pi]): at the end of a shuttle leg this is a turn of about pi;
3. else MOVE by ``min(step, distance to w_i)``.

So the true turnaround points stay within the estimate's error of the way-points, and a
world can be designed so that every landmark is either well inside or well outside the
sensor range at every stop (issue 10: which detections arrive then does not depend on
the truth). The commands are ordinary MOVE/TURN commands: the testbed applies its noise
to them as to any other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from .models import MOVE, NONE, TURN, wrap_angle

__all__ = ["RouteOptions", "route_command"]


@dataclass(frozen=True)
class RouteOptions:
    step: float = 5.0  # m, longest move
    reach: float = 1.5  # m, a way-point this close (by the estimate) is reached
    turn_tolerance: float = 0.1  # rad, smaller heading differences are driven through

    def __post_init__(self):
        for name in ("step", "reach", "turn_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"route {name} must be finite and > 0, got {v}")


def route_command(
    pose_in_own: Sequence[float],
    route_in_own: Sequence[Sequence[float]],
    index: int,
    repeat: bool,
    options: RouteOptions = RouteOptions(),
) -> tuple:
    """The next command ``(kind, amount, index)`` for a robot at the estimated pose
    ``(x, y, phi)`` on way-point ``index`` of ``route_in_own``; ``index`` is the way-point
    it heads for afterwards (``len(route)`` once a route without ``repeat`` is done)."""
    n = len(route_in_own)
    x, y, phi = (float(v) for v in pose_in_own)
    for _ in range(n + 1):  # at most one lap of reached way-points per turn
        if index >= n:
            if not repeat or n == 0:
                return NONE, 0.0, n
            index = 0
        wx, wy = (float(v) for v in route_in_own[index])
        distance = math.hypot(wx - x, wy - y)
        if distance > options.reach:
            break
        index += 1
    else:
        return NONE, 0.0, index  # every way-point within reach: nowhere to go
    turn = wrap_angle(math.atan2(wy - y, wx - x) - phi)
    if abs(turn) > options.turn_tolerance:
        return TURN, turn, index
    return MOVE, min(options.step, distance), index
