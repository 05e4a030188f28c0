"""How long a reliable DDS message takes over a lossy link, and the timeouts of a run
derived from it (no ROS needed).

Model (DDSI-RTPS reliable writer, Fast DDS as configured by
``config/dds/fastdds_multihost.xml``): a message of ``b`` bytes leaves as
``F = ceil(b / (M - h))`` datagrams (``M`` the transport's maximum message size, ``h``
the RTPS header and DATA_FRAG submessage header per datagram). Each datagram crosses the
path with probability ``1 - p`` (``p`` the path's loss). A datagram that is lost is
repaired by the writer's periodic heartbeat ``H``: the reader answers it with a
negative acknowledgement and the writer sends the fragment again, one *repair round*
of at most ``H + RTT`` (a whole heartbeat period to wait, in the worst case, then the
round trip). A round succeeds for one fragment when the heartbeat, the acknack and the
resent fragment all arrive: ``s = (1 - p)^3``. Fragments are repaired independently,
so after ``k`` rounds the message is still incomplete with probability at most

    P(incomplete after k) <= F p (1 - s)^k          (union bound over the fragments)

and the bound of a message is ``T(b) = RTT / 2 + k* (H + RTT)`` with ``k*`` the smallest
``k`` that makes that probability at most ``epsilon``. A service call is a request and
a reply: ``T(request) + T(reply)`` plus what the other side computes.

Every timeout of a multi-host run is such a bound (:func:`run_timeouts`), with
``epsilon`` the accepted probability that one call of the run times out although both
sides are alive; the sizes are bounds on the run's messages from the world file
(:func:`largest_map_bytes`). ``tests/test_dds_timing.py`` checks :func:`delivery_bound`
against a Monte Carlo simulation of the repair process.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from .entries import state_dim

RTPS_OVERHEAD = 20 + 36 + 8  # bytes per datagram: RTPS header, DATA_FRAG header, INFO_TS
SERVICE_OVERHEAD = 256  # bytes: headers, run id, sequence number, mac of a service message
HANDSHAKE_EPSILON = 0.1  # a handshake attempt is retried, so it waits for a usual answer


@dataclass(frozen=True)
class DdsSettings:
    max_message: int = 1400  # bytes per datagram (UDP payload)
    heartbeat: float = 0.1  # s, reliable writers' heartbeat period


@dataclass(frozen=True)
class LinkBudget:
    """The worst path a message of the run may take (robot to robot: two lossy links)."""

    rtt: float = 0.1  # s, round trip
    loss: float = 0.36  # probability that one datagram is lost on the path
    epsilon: float = 1e-6  # accepted probability that one message misses its bound


def _duration(node) -> float:
    if node is None:
        raise ValueError("no heartbeatPeriod")
    sec = node.findtext("{*}sec", default="0")
    nsec = node.findtext("{*}nanosec", default="0")
    return float(sec) + float(nsec) * 1e-9


def settings_from_profile(path) -> DdsSettings:
    """The transport's ``maxMessageSize`` and the default data writer's
    ``heartbeatPeriod`` of a Fast DDS XML profile file."""
    root = ET.parse(path).getroot()
    size = root.find(".//{*}transport_descriptor/{*}maxMessageSize")
    writer = root.find(".//{*}data_writer[@is_default_profile='true']")
    if size is None or writer is None:
        raise ValueError(f"{path}: no maxMessageSize or no default data_writer")
    return DdsSettings(int(size.text or 0), _duration(writer.find(".//{*}heartbeatPeriod")))


def fragments(nbytes: int, settings: DdsSettings) -> int:
    payload = settings.max_message - RTPS_OVERHEAD
    if payload <= 0:
        raise ValueError(f"max_message {settings.max_message} leaves no payload")
    return max(1, math.ceil(nbytes / payload))


def repair_rounds(nbytes: int, settings: DdsSettings, link: LinkBudget) -> int:
    """``k*``: repair rounds after which a message is complete with probability at least
    ``1 - epsilon`` (module docstring)."""
    p = link.loss
    if not 0.0 <= p < 1.0:
        raise ValueError(f"loss must be in [0, 1), got {p}")
    f = fragments(nbytes, settings)
    if f * p <= link.epsilon:
        return 0
    fail = 1.0 - (1.0 - p) ** 3
    return math.ceil(math.log(link.epsilon / (f * p)) / math.log(fail))


def delivery_bound(nbytes: int, settings: DdsSettings, link: LinkBudget) -> float:
    """``T(b)``: s within which a message of ``nbytes`` arrives but with probability
    ``epsilon``."""
    k = repair_rounds(nbytes, settings, link)
    return link.rtt / 2.0 + k * (settings.heartbeat + link.rtt)


def map_bytes(entries: int) -> int:
    """A MapState of ``entries`` landmarks/origins/sightings: the 3-vector pose and 2 per
    entry (``x``), the dense covariance, id, kind and 3 shape numbers per entry."""
    n = state_dim(entries)
    return 8 * n + 8 * n * n + entries * (8 + 1 + 24) + 64


def largest_map_bytes(landmarks: int, robots: int, rounds: int, sighting_interval: int) -> int:
    """A bound on one robot's map in a run: every landmark, every robot's origin and a
    sighting clone of every ordered pair of robots every ``sighting_interval`` rounds."""
    pairs = robots * (robots - 1)
    sightings = pairs * (rounds // max(1, sighting_interval) + 1)
    return map_bytes(landmarks + robots + sightings)


@dataclass(frozen=True)
class RunTimeouts:
    exchange: float  # s, robot: one GetMap call to a neighbour
    turn: float  # s, testbed: one TakeTurn call (includes the robot's exchanges)
    report: float  # s, testbed: the GetReport call, the largest message
    handshake: float  # s, testbed: one attempt of the start-up handshake
    peer_handshake: float  # s, robot: one attempt of its handshake with its peers

    def as_dict(self) -> dict:
        return {k: round(v, 3) for k, v in self.__dict__.items()}


def run_timeouts(
    landmarks: int,
    robots: int,
    rounds: int,
    sighting_interval: int,
    settings: DdsSettings,
    link: LinkBudget,
    compute: float = 2.0,
    concurrent: bool = True,
) -> RunTimeouts:
    """The timeouts of a run from the world's sizes and the DDS settings (module
    docstring). ``compute``: s the answering side may compute (a turn, an answer, a
    report) beyond the network; ``concurrent``: the robot asks its neighbours at once
    (one exchange per turn on the clock), else one after another."""
    big_map = largest_map_bytes(landmarks, robots, rounds, sighting_interval)
    small = SERVICE_OVERHEAD + 8 * 4 * robots  # a request: ids, versions, counts
    # A GetMap reply: the responder's map and the copies it relays (one per robot).
    exchange = (
        compute
        + delivery_bound(small, settings, link)
        + delivery_bound(robots * big_map, settings, link)
    )
    detections = SERVICE_OVERHEAD + 64 * (landmarks + robots)
    turn_network = delivery_bound(detections, settings, link) + delivery_bound(
        SERVICE_OVERHEAD, settings, link
    )
    exchanges = exchange if concurrent else exchange * max(0, robots - 1)
    turn = compute + turn_network + exchanges
    report = (
        compute
        + delivery_bound(SERVICE_OVERHEAD, settings, link)
        + delivery_bound(2 * big_map + 64 * rounds + 4096, settings, link)
    )
    # A handshake attempt is sent again when it is not answered, which costs nothing: it
    # waits for a usual answer, not a bound (epsilon 0.1: one attempt in ten may be sent
    # again needlessly). The robot answers the testbed's once it has heard from every
    # peer (a GetMap of no payload each way, all at once).
    usual = LinkBudget(link.rtt, link.loss, HANDSHAKE_EPSILON)
    ping = 2 * delivery_bound(small, settings, usual)
    peer_handshake = compute + ping
    handshake = compute + ping + peer_handshake
    return RunTimeouts(exchange, turn, report, handshake, peer_handshake)
