"""A tentative landmark's own update (``tentative_update: own``, a Schmidt update):
against a dense reference (the gain zeroed outside the landmark's columns, Joseph's
form), against sampling (the covariance it reports is the error's), and the property it
is for: a landmark updated that way and then dropped leaves the rest of the state as if
it was never detected. Then the association's rule (which pairings) and the option's
way from a world file to every filter."""

import numpy as np
import pytest

from maslam_robot import entries, models
from maslam_robot.association import MATCHED, NEW, Associator, Decision, Track
from maslam_robot.ekf import EkfSlam, entry_cols

from test_ekf import NOISE, built_filter, random_R, sample_gaussian

SENSORS = [models.DXDY_WORLD, models.RANGE_BEARING]


def _filter(rng, model, first_estimates=False):
    if model == models.DXDY_WORLD:
        return built_filter(rng)
    ekf = EkfSlam(1, NOISE, heading=0.4, sensor_model=model, first_estimates=first_estimates)
    ekf.predict_move(2.0)
    ekf.predict_turn(0.7)
    ids = list(range(1, 7))
    zs = np.column_stack([rng.uniform(2, 6, 6), rng.uniform(-1.2, 1.2, 6)])
    R = np.diag([0.05**2, 0.02**2])
    ekf.augment_points(ids, entries.LANDMARK, zs, [R] * 6)
    ekf.predict_move(1.0)
    return ekf


def _measure(ekf, rng, ids, R):
    """Detections of entries ``ids`` at their estimates, with noise."""
    cols = entry_cols([ekf.index(e) for e in ids]).reshape(-1, 2)
    h, _, _ = models.predict_measurements(ekf.sensor_model, ekf.x[:3], ekf.x[cols])
    return h + rng.multivariate_normal(np.zeros(2), R, len(ids))


def _jacobian(ekf, e):
    """H (2, n) of a detection of entry ``e`` by central differences of the model."""
    n = ekf.x.size
    c = entry_cols([ekf.index(e)])
    H = np.zeros((2, n))
    for j in list(range(3)) + list(c):
        dx = np.zeros(n)
        dx[j] = 1e-6
        hp = models.predict_measurements(
            ekf.sensor_model, (ekf.x + dx)[:3], (ekf.x + dx)[c][None]
        )[0]
        hm = models.predict_measurements(
            ekf.sensor_model, (ekf.x - dx)[:3], (ekf.x - dx)[c][None]
        )[0]
        H[:, j] = models.measurement_residual(ekf.sensor_model, hp, hm)[0] / 2e-6
    return H


@pytest.mark.parametrize("model", SENSORS)
def test_own_update_against_dense_schmidt_reference(model):
    rng = np.random.default_rng(11)
    ekf = _filter(rng, model)
    R = np.diag([0.05**2, 0.02**2]) if model == models.RANGE_BEARING else random_R(rng)
    e = 4
    z = _measure(ekf, rng, [e], R)
    x0, P0, H = ekf.x.copy(), ekf.P.copy(), _jacobian(ekf, e)
    h = models.predict_measurements(model, x0[:3], x0[entry_cols([ekf.index(e)])][None])[0]
    nu = models.measurement_residual(model, z, h)[0]
    # the reference: K = P H^T S^-1 with its rows zeroed outside the landmark's columns,
    # x + K nu and the Joseph form (I - K H) P (I - K H)^T + K R K^T
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    keep = np.zeros(x0.size, dtype=bool)
    keep[entry_cols([ekf.index(e)])] = True
    K[~keep] = 0.0
    I_KH = np.eye(x0.size) - K @ H
    P_ref = I_KH @ P0 @ I_KH.T + K @ R @ K.T
    x_ref = x0 + K @ nu
    accepted = ekf.update([e], z, R, own_only=[True])
    assert accepted.tolist() == [True]
    np.testing.assert_allclose(ekf.x, x_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ekf.P, P_ref, rtol=0, atol=1e-9)
    # the rest of the state is untouched, to the bit
    assert np.array_equal(ekf.x[~keep], x0[~keep])
    assert np.array_equal(ekf.P[np.ix_(~keep, ~keep)], P0[np.ix_(~keep, ~keep)])
    np.testing.assert_allclose(ekf.last_nis, [nu @ np.linalg.solve(S, nu)], rtol=1e-6)


def test_own_update_covariance_is_the_errors_by_sampling():
    """A linear system (dxdy_world): draw the truth from the prior, a detection of it,
    apply the own update to each draw's estimate; the errors' sample covariance is the
    reported P, the optimal update's is smaller (the Schmidt update gives up
    information, never claims more)."""
    rng = np.random.default_rng(12)
    ekf = built_filter(rng)
    R = random_R(rng)
    e = 5
    c = entry_cols([ekf.index(e)])
    N = 20000
    truth = sample_gaussian(rng, ekf.x, ekf.P, N)
    z = truth[:, c] - truth[:, :2] + rng.multivariate_normal(np.zeros(2), R, N)
    probe = ekf.copy()
    x0 = probe.x.copy()
    probe.update([e], z[0], R, own_only=[True])
    # the update is linear in z (dxdy_world): its gain, read off two more updates
    # moved by 1e-3 in each axis, applies to every draw
    K_u = np.empty((x0.size, 2))
    for axis in range(2):
        moved = ekf.copy()
        moved.update([e], z[0] + 1e-3 * np.eye(2)[axis], R, own_only=[True])
        K_u[:, axis] = (moved.x - probe.x) / 1e-3
    estimates = x0 + (z - (x0[c] - x0[:2])) @ K_u.T
    errors = estimates - truth
    keep = np.zeros(x0.size, dtype=bool)
    keep[c] = True
    keep[:3] = True
    emp = np.cov(errors[:, keep].T)
    reported = probe.P[np.ix_(keep, keep)]
    d = np.sqrt(np.diag(reported))
    np.testing.assert_allclose(emp / np.outer(d, d), reported / np.outer(d, d), atol=0.04)
    optimal = ekf.copy()
    optimal.update([e], z[0], R)
    gap = probe.P - optimal.P
    assert np.linalg.eigvalsh(0.5 * (gap + gap.T)).min() > -1e-12
    assert np.trace(gap) > 1e-6  # it did give something up


@pytest.mark.parametrize(
    "model, fej", [(SENSORS[0], False), (SENSORS[1], False), (SENSORS[1], True)]
)
def test_own_update_then_drop_leaves_the_state_as_before(model, fej):
    """The point of it: a tentative landmark started, detected again with its own
    update, then dropped (it expired) leaves the pose and the other landmarks exactly
    as if it had never been detected; with the full update they moved."""
    rng = np.random.default_rng(13)
    for own in (True, False):
        ekf = _filter(np.random.default_rng(13), model, fej)
        R = np.diag([0.05**2, 0.02**2]) if model == models.RANGE_BEARING else random_R(rng)
        ref = ekf.copy()
        z_new = np.array([[3.0, 0.3]])
        ekf.observe([99], entries.LANDMARK, z_new, [R])
        for f in (ekf, ref):
            f.predict_move(0.5)
        z = _measure(ekf, rng, [99, 2], R) + np.array([[0.02, -0.01], [0.0, 0.0]])
        ekf.observe([99, 2], entries.LANDMARK, z, [R, R], own_only=[own, False])
        ref.observe([2], entries.LANDMARK, z[1:], [R])
        ekf.drop_entries([ekf.index(99)])
        assert ekf.ids.tolist() == ref.ids.tolist()
        if own:
            np.testing.assert_allclose(ekf.x, ref.x, rtol=0, atol=1e-12)
            np.testing.assert_allclose(ekf.P, ref.P, rtol=0, atol=1e-12)
        else:
            assert np.max(np.abs(ekf.x - ref.x)) > 1e-4


def test_mixed_batch_nis_is_the_sum_of_the_two_batches():
    rng = np.random.default_rng(14)
    ekf = built_filter(rng)
    R = random_R(rng)
    z = _measure(ekf, rng, [1, 2, 5], R)
    seq = ekf.copy()
    ekf.update([1, 2, 5], z, R, own_only=[False, True, False])
    seq.update([1, 5], z[[0, 2]], R)
    first = float(seq.last_innovation @ np.linalg.solve(seq.last_S, seq.last_innovation))
    seq.update([2], z[1:2], R, own_only=[True])
    second = float(seq.last_innovation @ np.linalg.solve(seq.last_S, seq.last_innovation))
    np.testing.assert_allclose(ekf.x, seq.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ekf.P, seq.P, rtol=0, atol=1e-12)
    joint = float(ekf.last_innovation @ np.linalg.solve(ekf.last_S, ekf.last_innovation))
    np.testing.assert_allclose(joint, first + second, rtol=1e-9)
    assert len(ekf.last_nis) == 3


def test_which_pairings_stay_on_their_landmark():
    """Own: a pairing with a tentative landmark this hit does not confirm; the hit that
    confirms, and every later one, update the whole state; new landmarks have no
    update to restrict."""
    a = Associator(1, confirm_hits=3)
    a.tracks = {
        10: Track(10, 0, hits=1),  # its second hit: own
        11: Track(11, 0, hits=2),  # its third: confirms it, full
        12: Track(12, 0, hits=5, confirmed=True),
    }
    assert a.own_update(Decision(MATCHED, 10)) is True
    assert a.own_update(Decision(MATCHED, 11)) is False
    assert a.own_update(Decision(MATCHED, 12)) is False
    assert a.own_update(Decision(NEW, 13)) is False


def test_the_world_option_reaches_every_filter_and_bad_values_are_refused():
    """``tentative_update: own`` in a world file is every robot's parameter: the run
    equals the one given it as an override, to the bit, and differs from the default's
    (full); a bad value, or the option without hidden ids, is refused naming the field."""
    import copy

    import yaml

    from conftest import WORLDS
    from maslam_testbed.runner import run_in_process
    from maslam_testbed.world import WorldError, world_from_dict

    data = yaml.safe_load((WORLDS / "loop_hidden.yaml").read_text())
    assert world_from_dict(copy.deepcopy(data)).tentative_update == "full"  # the default
    for top, why in (
        ({"tentative_update": "partial"}, "full, own"),
        ({"tentative_update": "own", "landmark_ids": "known"}, "hidden"),
    ):
        bad = {**copy.deepcopy(data), **top}
        if bad["landmark_ids"] == "known":
            bad.pop("faults", None)
            bad.pop("size_sigma", None)
        with pytest.raises(WorldError) as err:
            world_from_dict(bad, "test.yaml")
        assert err.value.field == "tentative_update" and why in str(err.value)
    plain = world_from_dict(copy.deepcopy(data))
    keyed = world_from_dict({**copy.deepcopy(data), "tentative_update": "own"})

    def run(world, overrides=None):
        _, cores = run_in_process(world, 3, 60, overrides, track_coverage=False)
        return {
            rid: (c.ekf.x.copy(), c.ekf.P.copy(), c.config.tentative_update)
            for rid, c in cores.items()
        }

    by_key, by_flag, default = run(keyed), run(plain, {"tentative_update": "own"}), run(plain)
    for rid in by_key:
        assert by_key[rid][2] == by_flag[rid][2] == "own" and default[rid][2] == "full"
        assert np.array_equal(by_key[rid][0], by_flag[rid][0])
        assert np.array_equal(by_key[rid][1], by_flag[rid][1])
    assert any(not np.array_equal(by_key[r][0], default[r][0]) for r in by_key)
