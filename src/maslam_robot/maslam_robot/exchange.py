"""The map-exchange protocol between robots (paper 3.3.1), without ROS.

A robot asks a robot in radio range for maps with a :class:`MapRequest`:

- ``hard``: always answered (sent on first sight of the other robot);
- conditional: answered only if the responder holds a map that is *new for the asker*:
  one the asker does not hold, holds with fewer entries, or holds at a version at least
  ``resend_interval`` rounds older. The asker says what it holds (``have``), so the
  rule survives lost replies, and a map never goes back to the robot that built it.

``sighting_round >= 0`` says "I see you in this round": the responder clones its own
position under :func:`maslam_robot.entries.sighting_id` so both maps share that point.

The ROS adapter (``maslam_robot.node``) turns these into ``maslam_msgs_py/srv/GetMap``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .fusion import GaussianMap


@dataclass
class MapRequest:
    requester_id: int
    hard: bool = False
    sighting_round: int = -1
    have: dict = field(default_factory=dict)  # robot_id -> (version, entry count)
    coverage_since: int = -1  # responder's coverage version the requester holds


@dataclass
class MapReply:
    answered: bool
    reason: str = ""
    maps: list = field(default_factory=list)  # of GaussianMap; responder's own first
    coverage: object = None  # explore.PackedPieces (wire format), responder's frame
    coverage_version: int = -1

    def payload_bytes(self) -> int:
        cov = 0
        if self.coverage is not None:
            c = self.coverage
            cov = 8 * (len(c.coords) + len(c.ring_offsets) + len(c.polygon_offsets) + len(c.source_ids)) + 8
        return 8 + cov + sum(M.payload_bytes() for M in self.maps)


def is_new_for(M: GaussianMap, have: dict, resend_interval: int) -> bool:
    """Conditional-request rule: does the asker need this map?"""
    held = have.get(int(M.robot_id))
    if held is None:
        return True
    version, count = held
    return M.m > count or M.version - version >= resend_interval
