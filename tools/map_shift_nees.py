#!/usr/bin/env python3
"""How consistent a robot's own map is along one direction: the common shift of a group
of landmarks (their mean error), whose NEES an all-landmark ANEES can hide.

    tools/map_shift_nees.py WORLD [--runs 40] [--rounds 300] [--robot 1] [--columns 35 5]
        [--forward S] [--turn S] [--no-collisions] [--schedule true|nominal]

Runs the world in-process with sharing off, alone with the chosen robot, and for each
group of landmarks (those within 1 m of x = each --columns value) prints the mean over
runs of the shift's NEES (2 dof) and of each axis (1 dof each): 2 and 1 when consistent.
``--forward``/``--turn`` override the motion noise fractions. Run in the built
environment (e.g. after ``source install/setup.bash``).

Two switches change the simulator, for diagnosis only (they patch
:class:`maslam_testbed.sim.Simulator` in this process):

- ``--no-collisions``: moves are never stopped (robots pass through posts and walls).
- ``--schedule nominal``: *which* landmarks a robot detects is decided from its nominal
  pose (the start plus the commands, without their noise) instead of its true pose; the
  offsets are still measured from the true pose, with the same noise. The robots' sensor
  range is raised to 100 m (so that every offset passes their input checks) while the
  schedule keeps the world's range. ``--schedule true`` does the same with the true pose:
  today's simulator, but for that range change. With turn noise 0 and no collisions the
  model is linear and Gaussian, and the filter equals the batch least-squares estimate
  given the detections it got (to 1e-11, checked): a difference between the two
  schedules is then the selection by the truth of which detections exist.
"""

import argparse
import copy

import numpy as np
import yaml

from maslam_robot import entries
from maslam_robot.models import MOVE, TURN, move_pose, turn_pose
from maslam_testbed.runner import run_in_process
from maslam_testbed.sim import Simulator
from maslam_testbed.world import world_from_dict


def patch_simulator(schedule: str, schedule_range: float, no_collisions: bool) -> None:
    """The --schedule and --no-collisions switches (see the module docstring)."""
    if no_collisions:
        Simulator._clip_move = lambda self, rid, pose, distance: (distance, False)
    if schedule == "world":
        return
    apply, detections = Simulator.apply, Simulator.detections

    def nominal_of(self):
        if not hasattr(self, "_nominal"):
            self._nominal = {r: self.start(r) for r in self.robot_ids}
        return self._nominal

    def patched_apply(self, rid, kind, amount):
        out = apply(self, rid, kind, amount)
        nominal = nominal_of(self)
        if kind == MOVE:
            nominal[rid] = move_pose(nominal[rid], out.commanded)
        elif kind == TURN:
            nominal[rid] = turn_pose(nominal[rid], out.commanded)
        return out

    def patched_detections(self, rid):
        sensor = self.world.robot_by_id(rid).sensor
        true_pose = self._poses[rid].copy()
        measuring_range = sensor.range
        object.__setattr__(sensor, "range", schedule_range)
        if schedule == "nominal":
            self._poses[rid] = nominal_of(self)[rid].copy()
        scheduled = {d.id for d in detections(self, rid)}
        self._poses[rid] = true_pose
        object.__setattr__(sensor, "range", measuring_range)
        return [d for d in detections(self, rid) if d.id in scheduled]

    Simulator.apply, Simulator.detections = patched_apply, patched_detections


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("world")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=300)
    ap.add_argument("--robot", type=int, default=1)
    ap.add_argument("--columns", type=float, nargs="+", default=[35.0, 5.0])
    ap.add_argument("--forward", type=float, default=None)
    ap.add_argument("--turn", type=float, default=None)
    ap.add_argument("--no-collisions", action="store_true")
    ap.add_argument("--schedule", choices=("world", "true", "nominal"), default="world")
    a = ap.parse_args()
    data = copy.deepcopy(yaml.safe_load(open(a.world)))
    if a.forward is not None:
        data["noise"]["motion"]["forward"] = a.forward
    if a.turn is not None:
        data["noise"]["motion"]["turn"] = a.turn
    data["robots"] = [r for r in data["robots"] if r["id"] == a.robot]
    schedule_range = float(data["noise"]["sensor"]["range"])
    if a.schedule != "world":
        data["noise"]["sensor"]["range"] = 100.0
    world = world_from_dict(data)
    patch_simulator(a.schedule, schedule_range, a.no_collisions)
    start = np.asarray(world.robot_by_id(a.robot).start)
    values = []
    for seed in range(a.runs):
        _, cores = run_in_process(world, seed, a.rounds, {"fusion": "none"}, track_coverage=False)
        M = cores[a.robot].own_map()
        row = []
        for x in a.columns:
            cols, err = [], []
            for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
                p = world.landmark_by_id(e).point if entries.is_landmark_kind(k) else None
                if p is not None and abs(p[0] - x) < 1.0:
                    cols += list(entries.entry_columns(i))
                    err += (M.x[entries.entry_slice(i)] - (np.asarray(p) - start)).tolist()
            m = len(err) // 2
            if m == 0:  # this run never mapped that group (e.g. it drifted away)
                row += [np.nan] * 3
                continue
            A = np.zeros((2, 2 * m))
            A[0, 0::2] = A[1, 1::2] = 1.0 / m
            shift = A @ np.array(err)
            C = A @ M.P[np.ix_(cols, cols)] @ A.T
            row += [
                float(shift @ np.linalg.solve(C, shift)),
                shift[0] ** 2 / C[0, 0],
                shift[1] ** 2 / C[1, 1],
            ]
        values.append(row)
    v = np.nanmean(values, axis=0)
    mapped = np.sum(np.isfinite(values), axis=0)
    for j, x in enumerate(a.columns):
        print(
            f"landmarks at x = {x:g}: shift NEES {v[3 * j]:.2f} (2 dof), "
            f"x {v[3 * j + 1]:.2f}, y {v[3 * j + 2]:.2f} (1 dof each), "
            f"{mapped[3 * j]} of {a.runs} runs mapped them"
        )


if __name__ == "__main__":
    main()
