"""What the in-process live view puts on its channels (maslam_testbed.live), decoded as
Foxglove decodes it (protobuf, from the message's own schema), against the robot's map,
its coverage grid and its frames: every ellipse is the 95 % contour of its entry's
covariance ((p - c)^T P^-1 (p - c) = chi2_2(0.95) at every point), every landmark and
origin is there at its estimate in the robot's frame, grids carry the rasterised cells
byte for byte, transforms are robot_transforms' and the truth's."""

import numpy as np
import pytest
from scipy.stats import chi2

from conftest import WORLDS
from foxglove_decode import decode

from maslam_robot import entries, frames, grid
from maslam_testbed import live
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world


@pytest.fixture(scope="module")
def tiny():
    world = load_world(WORLDS / "tiny.yaml")
    loop, cores = run_in_process(world, 0, 40, {"fusion": "exact"})
    return world, loop, cores


def stamp():
    from foxglove.messages import Timestamp

    return Timestamp.from_epoch_secs(1.5)


def test_map_scene_is_the_fused_map_with_its_ellipses(tiny):
    world, loop, cores = tiny
    for n, spec in enumerate(world.robots):
        M = cores[spec.id].fused_map()
        (entity,) = decode(live.map_scene(M, stamp(), n)).entities
        assert entity.frame_id == frames.map_frame(spec.id)
        rows = [i for i, k in enumerate(M.kinds.tolist()) if k != entries.SIGHTING]
        located = frames.located_origins(M)
        assert located, "tiny's robots meet within 40 rounds"
        assert len(entity.lines) == len(rows)
        assert len(entity.cubes) == sum(M.kinds[i] == entries.ORIGIN for i in rows)
        assert len(entity.spheres) == len(rows) - len(entity.cubes)
        assert sorted(t.text for t in entity.texts) == sorted(
            f"O{j} by {spec.id}" for j in located
        )
        for i, line in zip(rows, entity.lines):
            s = entries.entry_slice(i)
            c, P = M.x[s], M.P[s, s]
            pts = np.array([[p.x, p.y] for p in line.points]) - c
            if not P.any():  # its own origin, known exactly: the ellipse is its point
                np.testing.assert_allclose(pts, 0.0, atol=1e-12)
                continue
            d2 = np.einsum("ni,ij,nj->n", pts, np.linalg.inv(P), pts)
            np.testing.assert_allclose(d2, chi2.ppf(0.95, 2), rtol=1e-6)
        (arrow,) = entity.arrows
        assert (arrow.pose.position.x, arrow.pose.position.y) == pytest.approx(M.x[:2])
        q = arrow.pose.orientation
        assert 2 * np.arctan2(q.z, q.w) == pytest.approx(M.x[2])


def test_grids_hold_the_rasterised_cells(tiny):
    world, loop, cores = tiny
    core = cores[1]
    M = core.fused_map()
    spec, cells = grid.belief_grid(M, core.coverage.union(), live.ROBOT_GRID_RESOLUTION)
    g = decode(live.grid_message(spec, cells, stamp(), frames.map_frame(1)))
    assert g.frame_id == "robot1/map" and g.column_count == spec.width
    assert g.row_stride == spec.width and g.cell_stride == 1
    assert (g.cell_size.x, g.cell_size.y) == (spec.resolution, spec.resolution)
    assert (g.pose.position.x, g.pose.position.y) == (spec.origin_x, spec.origin_y)
    got = np.frombuffer(g.data, dtype=np.int8).reshape(spec.height, spec.width)
    np.testing.assert_array_equal(got, cells)
    assert set(np.unique(got)) <= {-1, 0, 100} and (got == 100).any()  # its landmarks
    tspec, tcells = live.true_coverage_grid(world, loop.coverage)
    t = decode(live.grid_message(tspec, tcells, stamp(), frames.WORLD))
    assert t.frame_id == "world"
    got = np.frombuffer(t.data, dtype=np.int8).reshape(tspec.height, tspec.width)
    np.testing.assert_array_equal(got, tcells)
    seen = np.logical_or.reduce(list(loop.coverage.seen.values()))
    assert 0 < np.count_nonzero(got == 0) <= np.count_nonzero(seen)  # what they truly saw


def test_transforms_are_the_robots_and_the_truths(tiny):
    world, loop, cores = tiny
    M = cores[2].fused_map()
    expected = frames.robot_transforms(M)
    got = decode(live.frame_transforms(expected, stamp())).transforms
    assert [(t.parent_frame_id, t.child_frame_id) for t in got] == [
        (e.parent, e.child) for e in expected
    ]
    for t, e in zip(got, expected):
        assert (t.translation.x, t.translation.y) == pytest.approx((e.x, e.y))
        assert 2 * np.arctan2(t.rotation.z, t.rotation.w) == pytest.approx(e.yaw)
    poses = {spec.id: loop.sim.pose(spec.id) for spec in world.robots}
    (truth,) = decode(live.truth_scene(world, poses, stamp())).entities
    assert truth.frame_id == "world" and len(truth.arrows) == len(world.robots)
    circles = [lm for lm in world.landmarks if lm.shape == "circle"]
    assert len(truth.cylinders) == len(circles)
    assert len(truth.lines) == len(world.landmarks) - len(circles)
