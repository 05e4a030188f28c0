"""The delivery bound of a reliable DDS message over a lossy link (maslam_robot.dds_timing)
against a Monte Carlo simulation of the repair process it models, and the shipped Fast
DDS profile it reads."""

import math

import numpy as np
import pytest

from conftest import TOP

from maslam_robot import dds_timing as t

PROFILE = TOP / "config" / "dds" / "fastdds_multihost.xml"


def simulated_rounds(fragments, loss, runs, rng):
    """Repair rounds each simulated message needed: every fragment is sent once, then
    each missing one is repaired in a round when the heartbeat, the acknack and the
    resent fragment all cross (three independent datagrams)."""
    missing = rng.random((runs, fragments)) < loss
    rounds = np.zeros(runs, dtype=int)
    k = 0
    while missing.any():
        k += 1
        crossed = (rng.random((runs, fragments, 3)) >= loss).all(axis=2)
        still = missing.any(axis=1)
        rounds[still] = k
        missing &= ~crossed
    return rounds


@pytest.mark.parametrize("nbytes,loss", [(1_000, 0.05), (60_000, 0.05), (60_000, 0.36)])
def test_repair_rounds_bound_holds_against_simulation(nbytes, loss):
    settings = t.DdsSettings(1400, 0.1)
    link = t.LinkBudget(rtt=0.04, loss=loss, epsilon=0.01)
    f = t.fragments(nbytes, settings)
    assert f == math.ceil(nbytes / (1400 - t.RTPS_OVERHEAD))
    k = t.repair_rounds(nbytes, settings, link)
    runs = 5_000
    rounds = simulated_rounds(f, loss, runs, np.random.default_rng(7))
    s = (1 - loss) ** 3
    for j in (max(0, k - 2), k, k + 1):
        exact = 1 - (1 - loss * (1 - s) ** j) ** f  # P(some fragment needs more than j)
        seen = np.mean(rounds > j)
        sigma = math.sqrt(max(exact * (1 - exact), 1e-12) / runs)
        assert abs(seen - exact) < 5 * sigma + 2 / runs, (j, seen, exact)
        assert exact <= min(1.0, f * loss * (1 - s) ** j) + 1e-12  # the union bound
    assert np.mean(rounds > k) <= link.epsilon + 5 * math.sqrt(link.epsilon / runs)
    # k is the least such number of rounds under the union bound
    assert k == 0 or f * loss * (1 - s) ** (k - 1) > link.epsilon
    bound = t.delivery_bound(nbytes, settings, link)
    assert bound == pytest.approx(link.rtt / 2 + k * (settings.heartbeat + link.rtt))


def test_no_loss_no_repair_and_bad_settings_refused():
    settings = t.DdsSettings(1400, 0.1)
    assert t.repair_rounds(10**6, settings, t.LinkBudget(0.02, 0.0)) == 0
    with pytest.raises(ValueError, match="loss"):
        t.repair_rounds(100, settings, t.LinkBudget(0.02, 1.0))
    with pytest.raises(ValueError, match="payload"):
        t.fragments(100, t.DdsSettings(40, 0.1))


def test_timeouts_grow_with_loss_and_the_largest_message():
    settings = t.settings_from_profile(PROFILE)
    clean = t.run_timeouts(30, 3, 100, 10, settings, t.LinkBudget(0.08, 0.0))
    lossy = t.run_timeouts(30, 3, 100, 10, settings, t.LinkBudget(0.08, 0.36))
    assert lossy.report > clean.report and lossy.exchange > clean.exchange
    # a turn holds the robot's exchanges: concurrent, one exchange on the clock
    assert lossy.turn > lossy.exchange
    seq = t.run_timeouts(30, 3, 100, 10, settings, t.LinkBudget(0.08, 0.36), concurrent=False)
    assert seq.turn - lossy.turn == pytest.approx(lossy.exchange)  # two neighbours, not one
    # the map of a run: every landmark, origin and sighting clone, dense covariance
    assert t.map_bytes(10) > 8 * 23 * 23


def test_shipped_profile_fits_one_frame_and_says_its_heartbeat():
    s = t.settings_from_profile(PROFILE)
    assert s.max_message + 8 + 20 <= 1500  # UDP and IPv4 headers inside an Ethernet MTU
    assert s.heartbeat == pytest.approx(0.1)
    text = PROFILE.read_text()
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in text  # no shared memory
