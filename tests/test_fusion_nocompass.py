"""Fusion of many maps without a compass (fusion_nocompass.py): for two maps the same
as fusion_se2.fuse_two; for three maps tied by relay, the same mean and covariance as
scipy.optimize.least_squares on the stacked problem written out here; and the truth
inside the fused covariance (map and relative poses, dof 3) over Monte Carlo draws."""

import math

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from maslam_robot import entries
from maslam_robot.fusion import GaussianMap
from maslam_robot.consistency import nees
from maslam_robot.fusion_nocompass import fuse_all_se2
from maslam_robot.fusion_se2 import fuse_two

UNIQUE, LANDMARK, SIGHTING, ORIGIN = (
    entries.UNIQUE_LANDMARK,
    entries.LANDMARK,
    entries.SIGHTING,
    entries.ORIGIN,
)


def rot(t):
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def in_frame(frame, p):
    return rot(frame[2]).T @ (np.asarray(p) - frame[:2])


def rel(frame_a, frame_b):
    """B's frame seen from A."""
    return np.array([*in_frame(frame_a, frame_b[:2]), wrap(frame_b[2] - frame_a[2])])


def world(seed):
    rng = np.random.default_rng(seed)
    pts = {i: rng.uniform(-8, 8, 2) for i in range(1, 12)}
    frames = {
        1: np.array([0.5, -1.0, 0.4]),
        2: np.array([3.0, 2.0, -2.2]),
        3: np.array([-4.0, 5.0, 2.9]),
    }
    poses = {1: np.array([1.0, 1.0, 0.9]), 2: np.array([-2.0, 3.0, -1.0])}
    poses[3] = np.array([2.0, -3.0, 0.3])
    return rng, pts, frames, poses


def true_map(rid, ids_kinds, pts, frames, poses, rng, exact_pose=False):
    """Robot rid's map in its frame (truth) and a random covariance; its origin last."""
    f = frames[rid]
    pose = [*in_frame(f, poses[rid][:2]), wrap(poses[rid][2] - f[2])]
    x = np.concatenate([pose] + [in_frame(f, pts[i]) for i, _ in ids_kinds] + [np.zeros(2)])
    n = x.size
    A = rng.normal(size=(n - 2, n - 2)) * 0.05
    P = np.zeros((n, n))
    P[: n - 2, : n - 2] = A @ A.T + 0.01**2 * np.eye(n - 2)
    if exact_pose:  # at its start: pose exact, as a first clone of it
        P[:3, :] = 0.0
        P[:, :3] = 0.0
    ids = [i for i, _ in ids_kinds] + [entries.origin_id(rid)]
    kinds = [k for _, k in ids_kinds] + [ORIGIN]
    return GaussianMap(rid, 5, x, P, ids, kinds)


def sample(M, rng):
    S = M.copy()
    n = M.n - 2  # the origin stays exact
    w, V = np.linalg.eigh(M.P[:n, :n])
    S.x[:n] += V @ (np.sqrt(np.clip(w, 0, None)) * rng.standard_normal(n))
    return S


def test_two_maps_are_fuse_two():
    rng, pts, frames, poses = world(0)
    A = true_map(
        1,
        [(1, LANDMARK), (2, LANDMARK), (3, UNIQUE), (4, UNIQUE), (5, UNIQUE)],
        pts,
        frames,
        poses,
        rng,
    )
    B = true_map(
        2,
        [(3, UNIQUE), (4, UNIQUE), (5, UNIQUE), (6, LANDMARK), (7, LANDMARK)],
        pts,
        frames,
        poses,
        rng,
    )
    A, B = sample(A, rng), sample(B, rng)
    got = fuse_all_se2(A, [B])
    n_a, n_b = A.n - 2, B.n - 2  # without the exact origins
    ref = fuse_two(
        A.x[:n_a],
        A.P[:n_a, :n_a],
        [1, 2, 3, 4, 5],
        B.x[:n_b],
        B.P[:n_b, :n_b],
        [3, 4, 5, 6, 7],
        [3, 4, 5],
    )
    assert got.map.ids.tolist() == [1, 2, 3, 4, 5, -1, 6, 7, -2]
    # ours: A's state, origin -1, 6, 7, origin -2 = t; fuse_two: A's state, b's pose, 6, 7
    mine = np.concatenate([got.map.x[:n_a], got.map.x[n_a + 2 :]])
    theirs = np.concatenate([ref.x[:n_a], ref.x[n_a + 3 :], ref.T[:2]])
    np.testing.assert_allclose(mine, theirs, atol=1e-6)
    keep = list(range(n_a)) + list(range(n_a + 2, got.map.n))
    ref_sel = list(range(n_a)) + list(range(n_a + 3, ref.x.size))
    P_ref = ref.P[np.ix_(ref_sel, ref_sel)]
    P_mine = got.map.P[np.ix_(keep, keep)][:-2, :-2]
    scale = np.sqrt(np.outer(np.diag(P_ref), np.diag(P_ref)))
    assert np.max(np.abs(P_mine - P_ref) / scale) < 1e-6
    T, P_T = got.frames[2]
    np.testing.assert_allclose(T, ref.T, atol=1e-6)
    assert np.max(np.abs(P_T - ref.P_T) / np.sqrt(np.outer(np.diag(P_T), np.diag(P_T)))) < 1e-6
    assert got.map.x[n_a : n_a + 2].tolist() == [0.0, 0.0]  # our origin stays exact


def relay_maps(rng, pts, frames, poses):
    """a and b share a mutual sighting (two points: s1 = b's position, s2 = a's) and no
    unique landmark; b and c share two unique landmarks; a and c nothing (relay)."""
    s1, s2 = -(10**18) - 1, -(10**18) - 2
    pts = dict(pts)
    pts[s1], pts[s2] = poses[2][:2], poses[1][:2]
    A = true_map(
        1, [(1, LANDMARK), (2, LANDMARK), (s1, SIGHTING), (s2, SIGHTING)], pts, frames, poses, rng
    )
    B = true_map(
        2,
        [(2, LANDMARK), (s1, SIGHTING), (s2, SIGHTING), (8, UNIQUE), (9, UNIQUE), (3, LANDMARK)],
        pts,
        frames,
        poses,
        rng,
    )
    C = true_map(
        3,
        [(8, UNIQUE), (9, UNIQUE), (3, LANDMARK), (10, LANDMARK)],
        pts,
        frames,
        poses,
        rng,
        exact_pose=True,
    )
    return A, B, C, pts


def reference(A, others):
    """Stacked least squares, written out on its own: unknowns our pose, the T of each
    other map, one point per distinct entry (origins: ours 0, others' their t)."""
    maps = [A] + others
    frame_of = {M.robot_id: i for i, M in enumerate(others)}
    ids = []
    for M in maps:
        for e in M.ids.tolist():
            if e not in ids and not (e < 0 and -e <= 999):
                ids.append(e)
    nz = 3 + 3 * len(others) + 2 * len(ids)

    def point(z, e):
        if -1000 < e < 0:
            r = -e
            if r == A.robot_id:
                return np.zeros(2)
            i = frame_of[r]
            return z[3 + 3 * i : 5 + 3 * i]
        j = ids.index(e)
        o = 3 + 3 * len(others) + 2 * j
        return z[o : o + 2]

    parts = []
    for M in maps:
        own = M.robot_id == A.robot_id
        sel = [i for i, e in enumerate(M.ids.tolist()) if e != -M.robot_id]
        cols = ([0, 1, 2] if own else []) + [c for i in sel for c in (3 + 2 * i, 4 + 2 * i)]
        P = M.P[np.ix_(cols, cols)]
        if np.min(np.linalg.eigvalsh(P)) < 1e-10:
            P = P + 1e-10 * np.eye(len(cols))
        parts.append((M, own, sel, M.x[cols], np.linalg.inv(np.linalg.cholesky(P))))

    def residual(z):
        out = []
        for M, own, sel, y, Li in parts:
            h = []
            if own:
                h += list(z[:3])
            else:
                i = frame_of[M.robot_id]
                T = z[3 + 3 * i : 6 + 3 * i]
            for k in sel:
                p = point(z, int(M.ids[k]))
                h += list(p if own else rot(T[2]).T @ (p - T[:2]))
            r = np.array(h) - y
            if own:
                r[2] = wrap(r[2])
            out.append(Li @ r)
        return np.concatenate(out)

    return residual, ids, nz


def test_relay_is_the_stacked_least_squares_optimum():
    rng, pts, frames, poses = world(1)
    A, B, C, pts = relay_maps(rng, pts, frames, poses)
    A, B, C = sample(A, rng), sample(B, rng), sample(C, rng)
    got = fuse_all_se2(A, [C, B])  # order given does not matter: passes in id order
    assert set(got.joined) == {2, 3}
    residual, ids, nz = reference(A, [B, C])
    z0 = np.zeros(nz)
    z0[:3] = A.x[:3]
    z0[3:6] = got.frames[2][0] + 0.05  # near the answer, not at it
    z0[6:9] = got.frames[3][0] - 0.05
    for j, e in enumerate(ids):
        z0[9 + 2 * j : 11 + 2 * j] = got.map.point(e) + 0.02
    sol = least_squares(residual, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15, jac="3-point")
    cov = np.linalg.inv(sol.jac.T @ sol.jac)
    np.testing.assert_allclose(got.frames[2][0], sol.x[3:6], atol=1e-6)
    np.testing.assert_allclose(got.frames[3][0], sol.x[6:9], atol=1e-6)
    for j, e in enumerate(ids):
        np.testing.assert_allclose(got.map.point(e), sol.x[9 + 2 * j : 11 + 2 * j], atol=1e-6)
    np.testing.assert_allclose(got.map.point(-2), sol.x[3:5], atol=1e-6)
    for b, o in ((2, 3), (3, 6)):
        P_T, ref = got.frames[b][1], cov[o : o + 3, o : o + 3]
        assert np.max(np.abs(P_T - ref) / np.sqrt(np.outer(np.diag(ref), np.diag(ref)))) < 1e-4
    e = 10
    j = 9 + 2 * ids.index(e)
    ref = cov[j : j + 2, j : j + 2]
    np.testing.assert_allclose(got.map.block(e), ref, rtol=1e-4)


def test_relay_holds_the_truth_over_samples():
    """NEES of the fused landmarks and of each relative pose (dof 3) over 200 draws of
    the three maps' noise: means inside the two-sided 99 % chi-square bounds."""
    rng, pts, frames, poses = world(2)
    A0, B0, C0, pts = relay_maps(rng, pts, frames, poses)
    truth_T = {2: rel(frames[1], frames[2]), 3: rel(frames[1], frames[3])}
    n = 200
    v_map, v_T = [], {2: [], 3: []}
    for _ in range(n):
        got = fuse_all_se2(sample(A0, rng), [sample(B0, rng), sample(C0, rng)])
        F = got.map
        cols, err = [], []
        for i, (e, k) in enumerate(zip(F.ids.tolist(), F.kinds.tolist())):
            if entries.is_landmark_kind(k):
                cols += entries.entry_columns(i)
                err += list(F.x[entries.entry_slice(i)] - in_frame(frames[1], pts[e]))
        err = np.array(err)
        v_map.append(err @ np.linalg.solve(F.P[np.ix_(cols, cols)], err))
        for b in (2, 3):
            T, P_T = got.frames[b]
            d = T - truth_T[b]
            d[2] = wrap(d[2])
            v_T[b].append(d @ np.linalg.solve(P_T, d))
    dof = len(cols)
    lo, hi = chi2.ppf([0.005, 0.995], dof * n) / n
    assert lo <= np.mean(v_map) <= hi, (np.mean(v_map), lo, hi)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * n) / n
    for b in (2, 3):
        assert lo <= np.mean(v_T[b]) <= hi, (b, np.mean(v_T[b]), lo, hi)


def test_one_common_anchor_does_not_tie_the_frames():
    rng, pts, frames, poses = world(3)
    A = true_map(1, [(1, LANDMARK), (3, UNIQUE)], pts, frames, poses, rng)
    B = true_map(2, [(1, LANDMARK), (3, UNIQUE), (6, LANDMARK)], pts, frames, poses, rng)
    got = fuse_all_se2(A, [B])
    assert got.frames == {} and got.map.ids.tolist() == A.ids.tolist()


def test_exact_directions_stay_exact():
    """Our pose on its straight start: lateral position and heading exact (zero rows of
    P). The fused map keeps them exact (zero variance to round-off, so the NEES has the
    true rank, 1) and the rest is the problem with those unknowns eliminated, solved by
    scipy.optimize.least_squares: the limit of the jittered solution, not the jittered
    one (that leaves a false variance of 1e-10 there, counted as 2 more dof)."""
    rng, pts, frames, poses = world(4)
    ids_a = [(1, LANDMARK), (3, UNIQUE), (4, UNIQUE), (5, UNIQUE)]
    A = true_map(1, ids_a, pts, frames, poses, rng)
    A.P[1:3, :] = 0.0  # y and heading exact: a move along x from an exact start
    A.P[:, 1:3] = 0.0
    B = true_map(2, [(3, UNIQUE), (4, UNIQUE), (6, LANDMARK)], pts, frames, poses, rng)
    A, B = sample(A, rng), sample(B, rng)
    got = fuse_all_se2(A, [B])
    F = got.map
    assert F.ids.tolist() == [1, 3, 4, 5, -1, 6, -2]

    # the reference: unknowns pose x, T_B, points 1, 3, 4, 5, 6; pose y, heading fixed
    ids = [1, 3, 4, 5, 6]
    a_rows = [0] + list(range(3, 3 + 2 * 4))  # pose x and A's points (not y, heading)
    b_rows = list(range(3, 3 + 2 * 3))  # B's points (its pose marginalised)
    La = np.linalg.inv(np.linalg.cholesky(A.P[np.ix_(a_rows, a_rows)]))
    Lb = np.linalg.inv(np.linalg.cholesky(B.P[np.ix_(b_rows, b_rows)]))

    def point(z, e):
        j = 4 + 2 * ids.index(e)
        return z[j : j + 2]

    def residual(z):
        ra = [z[0]] + [c for e, _ in ids_a for c in point(z, e)]
        T = z[1:4]
        rb = [c for e in (3, 4, 6) for c in rot(T[2]).T @ (point(z, e) - T[:2])]
        return np.concatenate([La @ (np.array(ra) - A.x[a_rows]), Lb @ (rb - B.x[b_rows])])

    z0 = np.concatenate([[A.x[0]], got.frames[2][0] + 0.05, *[F.point(e) + 0.02 for e in ids]])
    sol = least_squares(residual, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15, jac="3-point")
    cov = np.linalg.inv(sol.jac.T @ sol.jac)
    # fused map's layout -> reference unknowns: pose x, points 1, 3, 4, 5, 6, t_B
    sel_f = [0, 3, 4, 5, 6, 7, 8, 9, 10, 13, 14, 15, 16]
    sel_r = [0, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 1, 2]
    np.testing.assert_allclose(F.x[sel_f], sol.x[sel_r], atol=1e-6)
    np.testing.assert_allclose(F.x[1:3], A.x[1:3], atol=1e-12)  # exact: as measured
    ref = cov[np.ix_(sel_r, sel_r)]
    mine = F.P[np.ix_(sel_f, sel_f)]
    assert np.max(np.abs(mine - ref) / np.sqrt(np.outer(np.diag(ref), np.diag(ref)))) < 1e-6
    T, P_T = got.frames[2]
    np.testing.assert_allclose(T, sol.x[1:4], atol=1e-6)
    ref_T = cov[1:4, 1:4]
    assert np.max(np.abs(P_T - ref_T) / np.sqrt(np.outer(np.diag(ref_T), np.diag(ref_T)))) < 1e-6
    # exact directions: no variance beyond round-off, so the pose NEES has dof 1
    assert np.max(np.abs(F.P[1:3, :])) < 1e-15 * np.max(np.abs(F.P))
    assert nees(F.x[:3] - A.x[:3], F.P[:3, :3])[1] == 1


def test_coincident_anchors_do_not_tie_the_frames():
    """B's only anchors in common are two clones of its position taken while it only
    turned (the same point, to the bit): they fix a translation, not a rotation, so B is
    not tied in; a third anchor a metre away ties it, to the least-squares optimum."""
    rng, pts, frames, poses = world(5)
    s1, s2, s3 = -(10**18) - 1, -(10**18) - 2, -(10**18) - 3
    pts = dict(pts)
    pts[s1] = pts[s2] = poses[2][:2]
    pts[s3] = poses[2][:2] + np.array([1.0, 0.0])
    A = true_map(1, [(1, LANDMARK), (s1, SIGHTING), (s2, SIGHTING)], pts, frames, poses, rng)
    B = true_map(2, [(s1, SIGHTING), (s2, SIGHTING), (6, LANDMARK)], pts, frames, poses, rng)
    B.x[3:5] = B.x[5:7]  # the two clones: one point in B, exactly
    got = fuse_all_se2(A, [B])
    assert got.frames == {} and got.map.ids.tolist() == A.ids.tolist()
    A3 = true_map(1, [(1, LANDMARK), (s1, SIGHTING), (s3, SIGHTING)], pts, frames, poses, rng)
    B3 = true_map(2, [(s1, SIGHTING), (s3, SIGHTING), (6, LANDMARK)], pts, frames, poses, rng)
    got = fuse_all_se2(A3, [B3])
    assert set(got.frames) == {2}
    d = got.frames[2][0] - rel(frames[1], frames[2])
    assert np.hypot(d[0], d[1]) < 1.0 and abs(wrap(d[2])) < 0.5
