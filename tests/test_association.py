"""Data association without ids (maslam_robot.association), against brute force.

- JCBB's answer equals an exhaustive search over every hypothesis (each detection
  unpaired or paired with one of its individually compatible landmarks, no landmark
  twice): most pairings, then least joint Mahalanobis distance, jointly compatible;
- its incremental D^2 equals nu^T S^-1 nu with the full Jacobian H (n columns);
- the cKDTree candidate search never misses a pairing that passes the gate;
- G = Cov(p_j - r, p_k - r) equals H P H^T;
- dropping a tentative landmark that no update used gives exactly the state without it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import chi2

from maslam_robot import entries
from maslam_robot.association import (
    Associator,
    MATCHED,
    NEW,
    UNUSED,
    candidate_search,
    individual_d2,
    jcbb,
    joint_d2,
    relative_covariance,
    sensor_candidate_search,
    sensor_covariance_blocks,
    shapes_compatible,
)
from maslam_robot.ekf import EkfSlam
from maslam_robot.models import DXDY_ROBOT, RANGE_BEARING, MotionNoise

PROB = 0.999
R = 0.05**2 * np.eye(2)


def random_state(rng, m, spread=8.0, scale=0.05, rank=None):
    """x, P of a pose and m entries (entry 0 the origin, zero variance), P a random
    correlated PSD matrix, about ``scale`` m std per coordinate."""
    n = entries.state_dim(m + 1)
    x = np.zeros(n)
    x[:2] = rng.uniform(-1, 1, 2)
    x[3 + 2 :] = rng.uniform(-spread, spread, 2 * m)
    rank = n if rank is None else rank
    A = rng.standard_normal((n, rank)) * scale * (np.sqrt(n / rank) if rank < n else 1.0)
    P = A @ A.T
    P[3:5, :] = 0.0
    P[:, 3:5] = 0.0
    return x, P


def problem(rng, m, k, crowd=0.4):
    """A small association problem: k detections of some of m landmarks crowded
    together (several candidates each), plus a false one."""
    x, P = random_state(rng, m, spread=crowd * 3)
    truth = rng.choice(m, size=min(k, m), replace=False)
    L = np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
    x_true = x + L @ rng.standard_normal(P.shape[0])
    zs = []
    for j in truth:
        s = entries.entry_slice(j + 1)
        zs.append(x_true[s] - x_true[:2] + 0.05 * rng.standard_normal(2))
    zs.append(rng.uniform(-crowd * 3, crowd * 3, 2) - x[:2])  # clutter
    return x, P, np.array(zs)


def ic_candidates(x, P, zs, m):
    """Individually compatible entries (indices 1..m) of each detection, best first."""
    t = chi2.ppf(PROB, 2)
    G = relative_covariance(P, np.arange(1, m + 1))
    cands, nu = [], {}
    for i, z in enumerate(zs):
        scored = []
        for a in range(m):
            s = entries.entry_slice(a + 1)
            v = z - (x[s] - x[:2])
            d2 = float(v @ np.linalg.solve(G[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] + R, v))
            if d2 <= t:
                scored.append((d2, a))
                nu[(i, a)] = v
        cands.append([a for _, a in sorted(scored)])
    return cands, nu, G


def exhaustive(x, P, zs, cands):
    """Every hypothesis, scored directly with the full H: (pairings, -D^2) best."""
    best, best_key = [], (0, 0.0)
    options = [[None] + c for c in cands]
    for choice in itertools.product(*options):
        used = [c for c in choice if c is not None]
        if len(used) != len(set(used)):
            continue
        pairs = [(i, c) for i, c in enumerate(choice) if c is not None]
        if not pairs:
            continue
        d2 = joint_d2(x, P, [(i, c + 1) for i, c in pairs], zs, R)
        if d2 > chi2.ppf(PROB, 2 * len(pairs)):
            continue
        key = (len(pairs), -d2)
        if key > best_key:
            best, best_key = pairs, key
    return best, -best_key[1]


@pytest.mark.parametrize("seed", range(40))
def test_jcbb_equals_exhaustive_search(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 7))
    k = int(rng.integers(1, 5))
    x, P, zs = problem(rng, m, k)
    cands, nu, G = ic_candidates(x, P, zs, m)
    got = jcbb(cands, nu, G, R, PROB)
    want, want_d2 = exhaustive(x, P, zs, cands)
    assert not got.capped
    assert sorted(got.pairs) == sorted(want)
    if want:
        assert got.d2 == pytest.approx(want_d2, rel=1e-9, abs=1e-12)
        direct = joint_d2(x, P, [(i, c + 1) for i, c in got.pairs], zs, R)
        assert got.d2 == pytest.approx(direct, rel=1e-9, abs=1e-12)


def test_problems_are_not_trivial():
    """The random problems above do have ambiguity: several candidates per detection,
    and hypotheses that the joint test refuses although each pairing passes alone."""
    multi = refused = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        m, k = int(rng.integers(2, 7)), int(rng.integers(1, 5))
        x, P, zs = problem(rng, m, k)
        cands, _, _ = ic_candidates(x, P, zs, m)
        multi += sum(len(c) > 1 for c in cands)
        for choice in itertools.product(*cands):
            if len(set(choice)) == len(choice) and choice:
                pairs = [(i, c + 1) for i, c in enumerate(choice)]
                refused += joint_d2(x, P, pairs, zs, R) > chi2.ppf(PROB, 2 * len(pairs))
    assert multi >= 20 and refused >= 10


def test_relative_covariance_is_H_P_Ht():
    rng = np.random.default_rng(3)
    x, P = random_state(rng, 5)
    idx = [4, 1, 3]
    H = np.zeros((6, P.shape[0]))
    for a, j in enumerate(idx):
        H[2 * a : 2 * a + 2, :2] = -np.eye(2)
        H[2 * a : 2 * a + 2, entries.entry_slice(j)] += np.eye(2)
    np.testing.assert_allclose(relative_covariance(P, idx), H @ P @ H.T, atol=1e-15)


@pytest.mark.parametrize("seed", range(20))
def test_candidate_search_misses_no_compatible_pairing(seed):
    rng = np.random.default_rng(100 + seed)
    m = 200
    x, P = random_state(rng, m, spread=10.0, scale=0.05 + 0.1 * rng.random(), rank=20)
    P *= 1.0 / P.shape[0]  # about scale m std per coordinate
    idx = np.arange(1, m + 1)
    cols = 3 + 2 * idx
    points = np.stack([x[cols], x[cols + 1]], axis=1)
    var_tr = P[cols, cols] + P[cols + 1, cols + 1]
    zs = points[rng.choice(m, 15)] - x[:2] + 0.3 * rng.standard_normal((15, 2))
    t = chi2.ppf(PROB, 2)
    found = candidate_search(x[:2], points, var_tr, P[:2, :2], R, zs, t)
    for i, z in enumerate(zs):
        brute = {a for a in range(m) if individual_d2(x, P, a + 1, z, R) <= t}
        assert brute <= set(found[i].tolist())
    assert sum(len(f) for f in found) < 15 * m / 4  # and it does cut the search


def test_shapes_compatible():
    t1 = chi2.ppf(PROB, 1)
    assert shapes_compatible((0.4, 0, 0), (0.41, 0, 0), 3, 0.05, t1)
    assert not shapes_compatible((0.4, 0, 0), (0.8, 0, 0), 3, 0.05, t1)
    assert not shapes_compatible((0.4, 0, 0), (0.0, 0.4, 0.0), 3, 0.05, t1)  # kinds
    assert shapes_compatible((0.0, 3.0, 0.0), (0.0, -3.02, 0.0), 2, 0.05, t1)  # an axis
    assert not shapes_compatible((0.0, 3.0, 0.0), (0.0, 0.0, 3.0), 2, 0.05, t1)


def test_drop_untouched_tentative_is_the_state_without_it():
    ekf = EkfSlam(1, MotionNoise(0.05, 0.02))
    ekf.predict_move(2.0)
    ekf.observe([7, 8], [0, 0], np.array([[1.0, 2.0], [3.0, -1.0]]), R)
    before = ekf.copy()
    ekf.observe([99], [0], np.array([[0.5, 0.5]]), R)  # tentative, never used again
    ekf.predict_move(1.0)
    before.predict_move(1.0)
    ekf.drop_entries([ekf.index(99)])
    np.testing.assert_array_equal(ekf.ids, before.ids)
    np.testing.assert_allclose(ekf.x, before.x, atol=1e-15)
    np.testing.assert_allclose(ekf.P, before.P, atol=1e-15)
    with pytest.raises(ValueError):
        ekf.drop_entries([0])  # the origin is the frame


def test_associator_pairs_new_and_unused():
    """A map of three posts: their detections are paired, a far one is new, and a
    second detection next to a mapped post (which JCBB pairs once) is not used."""
    a = Associator(1, PROB, 0.05)
    ekf = EkfSlam(1, MotionNoise(0.05, 0.02))
    shape = np.array([[0.4, 0.0, 0.0]] * 3)
    d = a.associate(ekf, np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]]), shape, R, 0)
    assert [x.how for x in d] == [NEW] * 3
    ekf.observe([x.entry_id for x in d], [0] * 3, [[2.0, 0], [0, 2.0], [-2.0, 0]], R, shape)
    a.record(d, shape, 0)
    zs = np.array([[2.01, 0.0], [0.0, 1.99], [4.0, 4.0], [2.02, 0.01]])
    d2 = a.associate(ekf, zs, np.array([[0.4, 0, 0]] * 4), R, 1)
    assert [x.how for x in d2[:3]] == [MATCHED, MATCHED, NEW]
    assert d2[0].entry_id == d[0].entry_id and d2[1].entry_id == d[1].entry_id
    assert d2[3].how == UNUSED
    assert all(entries.is_track_id(x.entry_id) for x in d2 if x.how != UNUSED)


def test_no_duplicate_next_to_a_confirmed_landmark():
    """A detection outside the 0.999 gate of a confirmed landmark but inside the
    exclusion distance starts nothing (it would be a duplicate); farther, it is new."""
    a = Associator(1, PROB, 0.05)
    ekf = EkfSlam(1, MotionNoise(0.05, 0.02))
    shape = np.array([[0.4, 0.0, 0.0]])
    d = a.associate(ekf, np.array([[2.0, 0.0]]), shape, R, 0)
    ekf.observe([d[0].entry_id], [0], [[2.0, 0.0]], R, shape)
    a.record(d, shape, 0)
    a.tracks[d[0].entry_id].confirmed = True
    S = relative_covariance(ekf.P, [1]) + R  # the pairing's covariance, isotropic here
    sigma = float(np.sqrt(S[0, 0]))
    t_gate, t_excl = chi2.ppf(PROB, 2), chi2.ppf(1 - 1e-6, 2)
    between = 2.0 + sigma * np.sqrt(0.5 * (t_gate + t_excl))
    beyond = 2.0 + sigma * np.sqrt(t_excl) * 1.01
    got = a.associate(ekf, np.array([[between, 0.0], [beyond, 0.0]]), np.repeat(shape, 2, 0), R, 1)
    assert [x.how for x in got] == [UNUSED, NEW]


# ------------------------------------------------------------------ nonlinear sensor models
def h_reference(model, pose, p):
    """The sensor models written out again (not models.predict_measurements)."""
    d = np.asarray(p, dtype=float) - np.asarray(pose[:2], dtype=float)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    if model == DXDY_ROBOT:
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return np.array([np.hypot(d[0], d[1]), np.arctan2(d[1], d[0]) - pose[2]])


def reference_d2(model, x, P, j, z, Rz):
    """d^2 of detection z paired with entry j, S from a finite-difference Jacobian of
    :func:`h_reference` over the whole state (n columns)."""
    n = x.shape[0]
    s = entries.entry_slice(j)

    def h(xx):
        return h_reference(model, xx[:3], xx[s])

    J = np.zeros((2, n))
    for c in list(range(3)) + list(range(s.start, s.stop)):
        e = np.zeros(n)
        e[c] = 1e-6
        J[:, c] = (h(x + e) - h(x - e)) / 2e-6
    nu = np.asarray(z) - h(x)
    if model == RANGE_BEARING:
        nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
    return float(nu @ np.linalg.solve(J @ P @ J.T + Rz, nu)), J


SENSOR_R = {DXDY_ROBOT: 0.05**2 * np.eye(2), RANGE_BEARING: np.diag([0.05**2, 0.01**2])}


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
@pytest.mark.parametrize("seed", range(10))
def test_sensor_candidate_search_misses_no_compatible_pairing(model, seed):
    """The radius around each detection's point holds every landmark whose pairing
    passes the gate with the linearised S (brute force with a finite-difference Jacobian
    over the whole state), with the heading's std from 0.005 to 0.12 rad and a detection
    next to the robot; and, with the heading known to a few centiradians, it cuts the
    search."""
    rng = np.random.default_rng(300 + seed)
    m = 150
    x, P = random_state(rng, m, spread=10.0, scale=0.05 + 0.1 * rng.random(), rank=20)
    P *= 4.0 / P.shape[0]  # about 0.1-0.3 m std per coordinate: many pairings pass
    x[2] = rng.uniform(-np.pi, np.pi)
    f = (0.005, 0.01, 0.02, 0.05, 0.12)[seed % 5] / np.sqrt(P[2, 2])  # heading std, rad
    P[2, :] *= f  # D P D with D = diag(1, 1, f, 1, ...): still a covariance
    P[:, 2] *= f
    Rz = SENSOR_R[model]
    idx = np.arange(1, m + 1)
    cols = 3 + 2 * idx
    points = np.stack([x[cols], x[cols + 1]], axis=1)
    var_tr = P[cols, cols] + P[cols + 1, cols + 1]
    picks = rng.choice(m, 15)
    zs = np.array([h_reference(model, x[:3], points[j]) for j in picks])
    zs += (
        0.3
        * rng.standard_normal((15, 2))
        * (np.array([1.0, 0.1]) if model == RANGE_BEARING else 1.0)
    )
    zs[0] = h_reference(model, x[:3], x[:2] + [0.3, 0.1])  # a detection next to the robot
    t = chi2.ppf(PROB, 2)
    found = sensor_candidate_search(model, x[:3], P[:3, :3], points, var_tr, Rz, zs, t)
    for i, z in enumerate(zs):
        brute = {a for a in range(m) if reference_d2(model, x, P, a + 1, z, Rz)[0] <= t}
        assert brute <= set(found[i].tolist()), (i, brute - set(found[i].tolist()))
    if P[2, 2] < 0.015**2:  # and with a heading known to a centiradian it cuts
        assert sum(len(f) for f in found) < 15 * m / 2


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_sensor_covariance_blocks_are_J_P_Jt(model):
    """``H P H^T`` of several entries (their cross-covariances through the pose and the
    map) and the predictions equal finite differences of the model written out again."""
    rng = np.random.default_rng(7)
    x, P = random_state(rng, 8)
    x[2] = 0.7
    js = [2, 5, 7]
    h, S = sensor_covariance_blocks(model, x, P, js)
    Js = [reference_d2(model, x, P, j, np.zeros(2), SENSOR_R[model])[1] for j in js]
    J = np.concatenate(Js)
    np.testing.assert_allclose(S, J @ P @ J.T, rtol=1e-6, atol=1e-12)
    for a, j in enumerate(js):
        np.testing.assert_allclose(h[a], h_reference(model, x[:3], x[entries.entry_slice(j)]))


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_associator_pairs_in_the_sensor_models_space(model):
    """Three posts mapped from a turned robot with a nonlinear sensor: detected again
    after a move and a turn (the filter's prediction), each is paired with its own
    landmark, a far one is new, a second look next to a mapped post is not used, and
    JCBB's joint distance is that of the dense reference."""
    Rz = SENSOR_R[model]
    ekf = EkfSlam(1, MotionNoise(0.05, 0.02), heading=0.4, sensor_model=model)
    a = Associator(1, PROB, 0.05)
    posts = np.array([[3.0, 0.5], [1.0, 3.0], [-2.5, 1.0]])
    shape = np.array([[0.4, 0.0, 0.0]] * 3)
    zs = np.array([h_reference(model, ekf.x[:3], p) for p in posts])
    d = a.associate(ekf, zs, shape, Rz, 0, model)
    assert [x.how for x in d] == [NEW] * 3
    ekf.observe([x.entry_id for x in d], [0] * 3, zs, np.array([Rz] * 3), shape)
    a.record(d, shape, 0)
    ekf.predict_move(1.0)
    ekf.predict_turn(0.8)
    pose = ekf.x[:3]
    far = pose[:2] + [4.0, 4.0]
    zs2 = np.array([h_reference(model, pose, p) for p in [*posts[:2], far, posts[0] + 0.02]])
    d2 = a.associate(ekf, zs2, np.array([[0.4, 0, 0]] * 4), Rz, 1, model)
    assert [x.how for x in d2] == [MATCHED, MATCHED, NEW, UNUSED]
    assert [x.entry_id for x in d2[:2]] == [x.entry_id for x in d[:2]]


# ------------------------------------------------------------------ false detections
@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_clutter_gate_is_the_likelihood_ratio(model):
    """``d^2 <= clutter_gate`` exactly where ``p_D N(nu; 0, S)`` (scipy's density) is at
    least ``CLUTTER_ODDS`` times the false detections' density at the detection (per
    unit of the sensor's space: ``lambda_A r`` for range and bearing)."""
    from scipy.stats import multivariate_normal

    from maslam_robot.association import CLUTTER_ODDS

    rng = np.random.default_rng(5)
    checked = {True: 0, False: 0}
    for _ in range(400):
        A = rng.normal(size=(2, 2)) * rng.choice([0.01, 0.1, 0.5])
        S = A @ A.T + 1e-4 * np.eye(2)
        nu = rng.normal(size=2) * np.sqrt(np.diag(S)) * rng.uniform(0.2, 3.0)
        z = np.array([rng.uniform(0.5, 6.0), rng.uniform(-3, 3)])
        a = Associator(1, PROB, 0.05, clutter_rate=float(rng.uniform(0.1, 3.0)))
        a.detection_probability = float(rng.uniform(0.5, 1.0))
        area_density = a.clutter_rate / float(rng.uniform(20.0, 110.0))
        density = area_density * (z[0] if model == RANGE_BEARING else 1.0)
        ratio = a.detection_probability * multivariate_normal.pdf(nu, cov=S) / density
        if ratio > 0 and abs(np.log(ratio / CLUTTER_ODDS)) < 1e-6:
            continue  # a tie: either answer is right
        d2 = float(nu @ np.linalg.solve(S, nu))
        det = np.array([np.linalg.det(S)])
        inside = d2 <= float(a.clutter_gate(det, z, model, area_density)[0])
        assert inside == (ratio >= CLUTTER_ODDS)
        checked[inside] += 1
    assert min(checked.values()) > 50  # both answers were tested


def test_a_false_detection_in_a_wide_gate_is_not_paired():
    """A robot lost after a long drive (position std over 0.5 m) sees a false detection
    inside the 0.999 gate of its confirmed post: without false detections expected it is
    paired; with one a turn over 50 m^2 it is ten times likelier a false detection and
    left unused (next to a confirmed landmark). The same robot before its drive pairs a
    true detection at d^2 about 4 either way: a tight gate is as before."""
    shape = np.array([[0.4, 0.0, 0.0]])

    def decide(clutter_rate, drive, d2_target):
        a = Associator(1, PROB, 0.05, clutter_rate=clutter_rate, detection_probability=0.9)
        ekf = EkfSlam(1, MotionNoise(0.05, 0.02))
        d = a.associate(ekf, np.array([[2.0, 0.0]]), shape, R, 0, visible_area=50.0)
        ekf.observe([d[0].entry_id], [0], [[2.0, 0.0]], R, shape)
        a.record(d, shape, 0)
        a.tracks[d[0].entry_id].confirmed = True
        for _ in range(drive):  # out and back: the same place, far less certain
            for step in (3.0, -3.0):
                ekf.predict_move(step)
        j = ekf.index(d[0].entry_id)
        S = relative_covariance(ekf.P, [j]) + R
        w, V = np.linalg.eigh(S)
        z = ekf.x[entries.entry_slice(j)] - ekf.x[:2] + np.sqrt(d2_target * w[-1]) * V[:, -1]
        got = a.associate(ekf, z[None, :], shape, R, 1, visible_area=50.0)[0]
        return got.how, float(np.sqrt(ekf.P[0, 0]))

    how, sigma = decide(0.0, 40, 10.0)
    assert sigma > 0.5 and how == MATCHED
    assert decide(1.0, 40, 10.0)[0] == UNUSED
    assert decide(1.0, 0, 4.0)[0] == MATCHED
    assert decide(0.0, 0, 4.0)[0] == MATCHED
