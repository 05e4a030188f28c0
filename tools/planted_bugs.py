#!/usr/bin/env python3
"""Plant the small realistic bugs that once passed the whole suite, one at a time, into a
copy of the pure packages, and run the fast tests against each (issue: a test suite
that catches real bugs). Every row must say CAUGHT; exit status 1 if one survives.

    source install/setup.bash  # the built environment (what ./maslam sources)
    .venv/bin/python tools/planted_bugs.py [pytest paths, default tests/test_guards.py]
"""

import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

TOP = pathlib.Path(__file__).resolve().parent.parent
SRC = TOP / "src"
MUTANTS = [
    (
        "gate 1 dof",
        "maslam_robot/ekf.py",
        "accepted = d2 <= self.gate_threshold(POINT_DIM)",
        "accepted = d2 <= self.gate_threshold(1)",
    ),
    (
        "gate no cross terms",
        "maslam_robot/ekf.py",
        "S_i = P_jj - P_jr - P_jr.transpose(0, 2, 1) + P[:2, :2] + Rs",
        "S_i = P_jj + P[:2, :2] + Rs",
    ),
    (
        "no heading wrap",
        "maslam_robot/ekf.py",
        "self.x[2] = models.wrap_angle(\n            float(self.x[2])\n        )",
        "self.x[2] = float(self.x[2])",
    ),
    (
        "R = sigma",
        "maslam_robot/models.py",  # the robot's R of every sensor model comes from here
        "    return sigma**2 * np.eye(2)",
        "    return sigma * np.eye(2)",
    ),
    (
        "own map sent back",
        "maslam_robot/exchange.py",
        "maps = [M for M in candidates if M.robot_id != rid]",
        "maps = list(candidates) + [h.map for r, h in self.held.items() if r == rid]",
    ),
    (
        "one round too few",
        "maslam_testbed/runner.py",
        "for r in range(rounds):",
        "for r in range(rounds - 1):",
    ),
]


def main() -> int:
    tests = sys.argv[1:] or ["tests/test_guards.py"]
    survived = 0
    for name, rel, a, b in MUTANTS:
        with tempfile.TemporaryDirectory() as tmp:
            for pkg in ("maslam_robot", "maslam_testbed"):
                shutil.copytree(SRC / pkg / pkg, pathlib.Path(tmp) / pkg)
            f = pathlib.Path(tmp) / rel
            text = f.read_text()
            if a not in text:
                print(f"{name:22s} NOT PLANTED: the code it mutates has changed")
                survived += 1
                continue
            f.write_text(text.replace(a, b, 1))
            env = dict(os.environ, PYTHONPATH=tmp + os.pathsep + os.environ.get("PYTHONPATH", ""))
            r = subprocess.run(
                [sys.executable, "-m", "pytest", *tests, "-q", "-x", "-p", "no:cacheprovider"],
                cwd=TOP,
                env=env,
                capture_output=True,
                text=True,
            )
            lines = r.stdout.strip().splitlines()
            last = lines[-1] if lines else r.stderr[-300:]
            survived += r.returncode == 0
            print(f"{name:22s} {'CAUGHT' if r.returncode else 'SURVIVED'}: {last}")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
