"""Errors and consistency of a robot's estimate against the testbed's truth. Pure numpy.

Every robot estimates in its own frame: origin at its TRUE start, world-aligned axes
(with a compass) or x along its TRUE start heading ``theta_a`` (without). So the truth of
a point ``p_in_world`` in robot ``a``'s frame is ``R(theta_a)^T (p_in_world - start_a)``
(``theta_a = 0`` with a compass: ``World.to_own_frame``), of its heading
``phi - theta_a``; of robot ``b``'s origin, ``start_b`` so transformed; of a sighting of
robot ``r`` at round ``k``, ``r``'s true position then (the turn loop records it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from maslam_robot import entries
from maslam_robot.consistency import nees_parts
from maslam_robot.models import wrap_angle


def truth_of_entry(entry_id: int, kind: int, world, sighting_truth: dict):
    """True position of an entry in the WORLD frame, or None if unknown."""
    try:
        if entries.is_landmark_kind(kind):
            return np.asarray(world.landmark_by_id(int(entry_id)).point, dtype=float)
        if kind == entries.ORIGIN:
            return np.asarray(world.robot_by_id(-int(entry_id)).start, dtype=float)
    except KeyError:  # an id the world does not have: nothing to compare with
        return None
    if kind == entries.SIGHTING:
        p = sighting_truth.get(int(entry_id))
        return None if p is None else np.asarray(p, dtype=float)
    return None


def origin_pose_error(world, robot_id: int, other: int, T, P_T) -> dict:
    """Without a compass: robot ``other``'s frame as robot ``robot_id`` estimates it,
    ``T = (x, y, theta)`` with 3x3 covariance ``P_T``, against the truth (its start pose
    in our frame): ``heading_error`` (rad) and the NEES with dof 3."""
    start_b, theta_b = world.frame_of(other)
    _, theta_a = world.frame_of(robot_id)
    truth = np.array(
        [*world.to_own_frame(robot_id, [start_b])[0], wrap_angle(float(theta_b - theta_a))]
    )
    err = np.asarray(T, dtype=float) - truth
    err[2] = wrap_angle(float(err[2]))
    v, dof, out = nees_parts(err, np.asarray(P_T, dtype=float))
    return {
        "error": float(math.hypot(err[0], err[1])),
        "heading_error": float(abs(err[2])),
        "nees": v,
        "nees_dof": dof,
        "outside_support": out,
    }


def evaluate(
    M,
    world,
    robot_id: int,
    true_pose_in_world,
    sighting_truth: dict,
    labels=None,
    origin_poses=None,
) -> dict:
    """Errors and NEES of map ``M`` (robot ``robot_id``'s frame) against the truth.

    ``labels`` (hidden ids): ``{entry id: true landmark id, 0 for none}`` of the
    landmarks robots named themselves (:mod:`association_metrics`); a landmark labelled
    0 (started by a false detection) has no truth and is left out. ``origin_poses``
    (no compass): ``{robot: (T, P_T)}``, the estimated frames; their origins are then
    judged as poses (:func:`origin_pose_error`, dof 3)."""
    start = np.asarray(world.robot_by_id(robot_id).start, dtype=float)
    true_pose_own = np.array(
        [true_pose_in_world[0] - start[0], true_pose_in_world[1] - start[1], true_pose_in_world[2]]
    )
    compass = getattr(world, "compass", True)
    if not compass:
        _, theta = world.frame_of(robot_id)
        true_pose_own[:2] = world.to_own_frame(robot_id, true_pose_in_world[:2])[0]
        true_pose_own[2] = wrap_angle(float(true_pose_in_world[2]) - theta)
    err_pose = M.x[:3] - true_pose_own
    err_pose[2] = wrap_angle(err_pose[2])
    pose_nees, pose_dof, pose_out = nees_parts(err_pose, M.P[:3, :3])
    lm_cols, lm_err, lm_sq = [], [], []
    map_cols, map_err = [], []
    origins = []
    own_origin = entries.origin_id(robot_id)
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if e == own_origin:
            continue
        if labels is not None and e in labels:
            truth = truth_of_entry(labels[e], k, world, sighting_truth) if labels[e] else None
        else:
            truth = truth_of_entry(e, k, world, sighting_truth)
        if truth is None:
            continue
        cols = entries.entry_columns(i)
        err = M.x[cols] - ((truth - start) if compass else world.to_own_frame(robot_id, truth)[0])
        if entries.is_landmark_kind(k):
            lm_cols += cols
            lm_err += err.tolist()
            lm_sq.append(float(err @ err))
        if k in (entries.ORIGIN, entries.LANDMARK, entries.UNIQUE_LANDMARK):
            map_cols += cols
            map_err += err.tolist()
        if k == entries.ORIGIN:
            o_nees, o_dof, o_out = nees_parts(err, M.P[np.ix_(cols, cols)])
            origins.append(
                {
                    "of": -e,
                    "error": float(math.hypot(*err)),
                    "nees": o_nees,
                    "nees_dof": o_dof,
                    "outside_support": o_out,
                }
            )
            if origin_poses is not None and -e in origin_poses:
                origins[-1].update(origin_pose_error(world, robot_id, -e, *origin_poses[-e]))
    out: dict[str, Any] = {
        "pose_error": {
            "xy": float(math.hypot(err_pose[0], err_pose[1])),
            "heading": float(abs(err_pose[2])),
        },
        "landmarks_known": len(lm_sq),
        "landmark_rmse": float(math.sqrt(np.mean(lm_sq))) if lm_sq else None,
        "nees": {"pose": pose_nees, "pose_dof": pose_dof, "pose_outside_support": pose_out},
        "origins": origins,
    }
    if lm_cols:
        v, d, o = nees_parts(np.array(lm_err), M.P[np.ix_(lm_cols, lm_cols)])
        out["nees"]["landmarks"], out["nees"]["landmarks_dof"] = v, d
        out["nees"]["landmarks_outside_support"] = o
    else:
        out["nees"]["landmarks"], out["nees"]["landmarks_dof"] = None, 0
    if map_cols:
        v, d, o = nees_parts(np.array(map_err), M.P[np.ix_(map_cols, map_cols)])
        out["nees"]["map"], out["nees"]["map_dof"] = v, d
        out["nees"]["map_outside_support"] = o
    else:
        out["nees"]["map"], out["nees"]["map_dof"] = None, 0
    return out
