"""What a run leaves behind: summary.json, map.png, a progress bar and a table, and how
the run went (:func:`add_health`) with the exit status it gives ``./maslam run``."""

from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np

from maslam_robot import entries
from maslam_robot.auth import REASONS as REFUSAL_REASONS

CHI2_2DOF_95 = 5.991464547107979

# Exit statuses of ``./maslam run`` (README "Exit status"); 2 is a bad command line or
# world file, 130 an interrupt.
EXIT_OK = 0
EXIT_ROBOT_LOST = 3  # the run ended, but a robot was lost (no report, or gone at the end)
EXIT_NOT_CLEAN = 4  # every robot reported, but turns failed or messages were refused


def _refusals(counts) -> dict:
    counts = counts if isinstance(counts, dict) else {}
    return {reason: int(counts.get(reason, 0)) for reason in REFUSAL_REASONS}


def add_health(summary: dict, refused_testbed=None, refused_robots=None) -> dict:
    """Put how the run went into ``summary`` (and return it): per robot ``refused`` (the
    messages it refused, by reason), and ``health``: ``status`` (``clean``,
    ``not clean``: turns failed or messages refused, ``robots lost``), ``lost_robots``,
    ``turn_failures`` (all robots), ``refused`` (testbed and robots, by reason) and
    ``refused_testbed``. A lost robot sent no report: its refusals are unknown (0)."""
    refused_robots = refused_robots or {}
    total = _refusals(refused_testbed)
    for r in summary["robots"]:
        r["refused"] = _refusals(refused_robots.get(r["id"]))
        for reason, n in r["refused"].items():
            total[reason] += n
    lost = [r["id"] for r in summary["robots"] if r["lost"]]
    failures = sum(int(r["turn_failures"]) for r in summary["robots"])
    if lost:
        status = "robots lost"
    elif failures or any(total.values()):
        status = "not clean"
    else:
        status = "clean"
    summary["health"] = {
        "status": status,
        "lost_robots": lost,
        "turn_failures": failures,
        "refused": total,
        "refused_testbed": _refusals(refused_testbed),
    }
    return summary


def exit_status(summary: dict) -> int:
    """``./maslam run``'s exit status for a run that ended and wrote ``summary``."""
    status = summary["health"]["status"]
    if status == "robots lost":
        return EXIT_ROBOT_LOST
    return EXIT_OK if status == "clean" else EXIT_NOT_CLEAN


def health_lines(summary: dict) -> list:
    """What the table says under its rows when the run was not clean (else nothing)."""
    h = summary["health"]
    if h["status"] == "clean":
        return []
    parts = []
    if h["lost_robots"]:
        parts.append(f"robots lost: {', '.join(str(r) for r in h['lost_robots'])}")
    if h["turn_failures"]:
        parts.append(f"{h['turn_failures']} turns failed")
    refused = {k: v for k, v in h["refused"].items() if v}
    if refused:
        parts.append(
            "messages refused: " + ", ".join(f"{n} {reason}" for reason, n in refused.items())
        )
    return [f"NOT A CLEAN RUN ({h['status']}): " + "; ".join(parts) + " (see summary.json)"]


class Progress:
    """A plain progress bar on stderr (no dependency); silent when disabled."""

    def __init__(self, total: int, enabled: bool = True, label: str = "rounds"):
        self.total = max(int(total), 1)
        self.enabled = enabled
        self.label = label
        self._last = -1
        self._tty = sys.stderr.isatty()

    def __call__(self, done: int, total: int | None = None):
        if not self.enabled:
            return
        total = total or self.total
        # On a terminal redraw in place; in a log, one line per 10 %.
        pct = int(100 * done / total) if self._tty else 10 * int(10 * done / total)
        if pct == self._last and done != total:
            return
        self._last = pct
        width = 30
        filled = int(width * done / total)
        end = "" if self._tty else "\n"
        sys.stderr.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} {self.label}{end}"
        )
        sys.stderr.flush()

    def close(self):
        if self.enabled and self._tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _ellipse_points(center, P2, k=CHI2_2DOF_95, n=48):
    w, v = np.linalg.eigh(0.5 * (P2 + P2.T))
    w = np.sqrt(np.clip(w, 0.0, None) * k)
    t = np.linspace(0.0, 2.0 * math.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (v @ (w[:, None] * circle)).T + center


def plot_map(path, world, loop, results: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(
        figsize=(
            10,
            10 * (world.bounds[3] - world.bounds[1]) / max(world.bounds[2] - world.bounds[0], 1e-9)
            + 0.5,
        )
    )
    xmin, ymin, xmax, ymax = world.bounds
    ax.plot([xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], "k-", lw=2)
    for lm in world.landmarks:
        if lm.shape == "circle":
            ax.add_patch(plt.Circle(lm.point, lm.radius, color="0.6", zorder=1))
        else:
            ax.plot(
                [lm.start[0], lm.end[0]],
                [lm.start[1], lm.end[1]],
                "-",
                color="0.45",
                lw=3,
                zorder=1,
            )
        ax.plot(*lm.point, "k+", ms=6, zorder=2)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, spec in enumerate(world.robots):
        c = colors[n % len(colors)]
        true_path = np.array(loop.sim.path(spec.id))
        ax.plot(
            true_path[:, 0],
            true_path[:, 1],
            "-",
            color=c,
            lw=1.0,
            alpha=0.5,
            label=f"robot {spec.id} true path",
        )
        res = results.get(spec.id)
        if res is None:
            continue
        # The robot's frame in the world: its true start (and start heading without a
        # compass), so its own-frame estimates are drawn where it believes they are.
        start, angle = world.frame_of(spec.id)
        turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        est_path = np.array(res["stats"].get("path_in_own", []))
        if len(est_path):
            est_xy = world.to_world_frame(spec.id, est_path[:, :2])
            ax.plot(
                est_xy[:, 0],
                est_xy[:, 1],
                "--",
                color=c,
                lw=1.0,
                label=f"robot {spec.id} estimated path",
            )
        wkt = res["stats"].get("coverage_wkt")
        if wkt:
            import shapely
            from shapely import affinity

            believed = shapely.from_wkt(wkt)
            if angle != 0.0:
                believed = affinity.rotate(believed, angle, origin=(0.0, 0.0), use_radians=True)
            believed = affinity.translate(believed, float(start[0]), float(start[1]))
            for poly in shapely.get_parts(believed):
                if poly.geom_type == "Polygon":
                    xs, ys = poly.exterior.xy
                    ax.fill(xs, ys, color=c, alpha=0.08, lw=0)
                    ax.plot(xs, ys, "-", color=c, lw=0.4, alpha=0.5)
        M = res["fused"]
        for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
            if k == entries.SIGHTING:
                continue
            s = entries.entry_slice(i)
            center = world.to_world_frame(spec.id, M.x[s])[0]
            pts = _ellipse_points(center, turn @ M.P[s, s] @ turn.T)
            style = "-" if k != entries.ORIGIN else ":"
            ax.plot(pts[:, 0], pts[:, 1], style, color=c, lw=0.8)
            marker = "x" if k != entries.ORIGIN else "s"
            ax.plot(*center, marker, color=c, ms=4)
            if k == entries.ORIGIN and e != entries.origin_id(spec.id):
                ax.annotate(f"O{-e} by {spec.id}", center, fontsize=7, color=c)
        ax.plot(*world.to_world_frame(spec.id, M.x[:2])[0], "o", color=c, ms=7, mfc="none")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m] (world)")
    ax.set_title(
        f"{world.name}: truth (grey), each robot's fused map with 95% ellipses,\n"
        "paths (true solid, estimated dashed), area each robot believes seen (shaded)",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(out_dir, summary: dict, world, loop, results: dict):
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    plot_map(out / "map.png", world, loop, results)
    if summary.get("coverage_series"):
        plot_coverage(out / "coverage.png", summary)
    if summary.get("gather") and loop.gather is not None:
        from .gather_track import plot_gather_run

        plot_gather_run(out / "gather.png", summary, world, loop.gather.positions)
    from .report import write_report

    write_report(out)  # written again by run_dds once run.gif is there
    return out


def plot_coverage(path, summary: dict):
    """True coverage over rounds: each robot's own, and all robots together."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = summary["coverage_series"]
    rounds = [s["round"] + 1 for s in series]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(rounds, [100 * s["world"] for s in series], "k-", lw=2, label="all robots (union)")
    for rid in series[0]["own"]:
        ax.plot(rounds, [100 * s["own"][rid] for s in series], "-", lw=1, label=f"robot {rid} own")
    ax.set_xlabel("round")
    ax.set_ylabel("% of the free area truly seen")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(
        f"{summary['world']}: coverage measured by the testbed (true poses, true occlusion)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def format_table(summary: dict) -> str:
    head = (
        f"{'robot':>5} {'pose xy m':>9} {'head rad':>8} {'lm':>4} {'lm rmse m':>9} "
        f"{'NEES pose':>9} {'NEES lm':>8} {'coll':>4} {'origins (m, how)':<30}"
    )
    where = f"  domain {summary['domain']}" if summary.get("domain") is not None else ""
    lines = [
        f"world {summary['world']}  seed {summary['seed']}  rounds {summary['rounds']}  "
        f"mode {summary['mode']}{where}  {summary['wall_s']:.1f} s",
        head,
    ]

    def f(v, fmt):
        return format(v, fmt) if isinstance(v, (int, float)) else "-"

    for r in summary["robots"]:
        if "pose_error" not in r:
            lines.append(f"{r['id']:>5}  lost")
            continue
        nees = r["nees"]
        landmark_nees = (
            nees["landmarks"] / max(nees["landmarks_dof"], 1)
            if nees["landmarks"] is not None
            else None
        )
        origins = ", ".join(
            f"O{o['of']} {o['error']:.2f} {o.get('how', '')}" for o in r["origins"]
        )
        lines.append(
            f"{r['id']:>5} {f(r['pose_error']['xy'], '9.3f')} "
            f"{f(r['pose_error']['heading'], '8.4f')} "
            f"{r['landmarks_known']:>4} {f(r['landmark_rmse'], '9.3f')} "
            f"{f(nees['pose'] / max(nees['pose_dof'], 1), '9.2f')} "
            f"{f(landmark_nees, '8.2f')} "
            f"{r['collisions']:>4} {origins:<30}"
        )
    lines.append("NEES columns are normalised by their dimension (about 1 when consistent).")
    if "health" in summary:
        lines += health_lines(summary)
    return "\n".join(lines)
