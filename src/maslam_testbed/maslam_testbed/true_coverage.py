"""True coverage, measured by the testbed: what each robot's sensor really saw.

The world's free area (bounds minus obstacles) is sampled on a square grid of cell
centres (``resolution`` m). After every turn, the cells inside the robot's true
visibility polygon (true pose, true occlusion: ``Simulator.true_visibility``) are marked
seen by that robot. Fractions are of the free cells. A robot's *fused* coverage is the
union of the cells seen by the robots whose coverage it holds (its own included).
A grid keeps the cost per turn bounded whatever the history (polygon unions grow).
"""

from __future__ import annotations

import numpy as np
import shapely


class TrueCoverage:
    def __init__(self, world, robot_ids, resolution: float = 0.1):
        xmin, ymin, xmax, ymax = world.bounds
        xs = np.arange(xmin + resolution / 2, xmax, resolution)
        ys = np.arange(ymin + resolution / 2, ymax, resolution)
        gx, gy = np.meshgrid(xs, ys)
        pts = np.column_stack([gx.ravel(), gy.ravel()])
        obstacles = world.obstacles_geometry()
        free = (
            ~shapely.contains_xy(obstacles, pts[:, 0], pts[:, 1])
            if not obstacles.is_empty
            else np.ones(len(pts), bool)
        )
        self.points = pts[free]
        self.resolution = resolution
        self.seen = {int(r): np.zeros(len(self.points), bool) for r in robot_ids}
        self.series: list[dict] = []  # per round: {"round", "world", "own": {rid: fraction}}

    def add_view(self, robot_id: int, polygon) -> None:
        if polygon.is_empty:
            return
        x0, y0, x1, y1 = polygon.bounds
        p = self.points
        near = np.flatnonzero(
            (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        )
        inside = shapely.contains_xy(polygon, p[near, 0], p[near, 1])
        self.seen[int(robot_id)][near[inside]] = True

    def fraction(self, robot_ids) -> float:
        robot_ids = [int(r) for r in robot_ids if int(r) in self.seen]
        if not robot_ids or not len(self.points):
            return 0.0
        mask = np.logical_or.reduce([self.seen[r] for r in robot_ids])
        return float(np.count_nonzero(mask) / len(self.points))

    def world_fraction(self) -> float:
        return self.fraction(self.seen)

    def overlap(self) -> float:
        """Sum of per-robot coverage minus their union (fractions of the free area)."""
        return float(sum(self.fraction([r]) for r in self.seen) - self.world_fraction())

    def end_round(self, round_: int) -> None:
        self.series.append(
            {
                "round": int(round_),
                "world": self.world_fraction(),
                "own": {str(r): self.fraction([r]) for r in self.seen},
            }
        )
