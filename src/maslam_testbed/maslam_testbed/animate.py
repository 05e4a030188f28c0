"""run.gif: an animation of a recorded run (``run.mcap``, see :mod:`.recorder`).

One frame per round (subsampled to at most ``max_frames``), drawn in the world frame:
the world's bounds and landmarks (grey), each robot's true pose and path (solid, from
``/testbed/ground_truth``) and its estimated pose, path and fused map with 95 % ellipses
(dashed and in its colour, from ``/robot<id>/fused_state``: its own frame, drawn by adding
its true start). Estimated origins of other robots are squares with dotted ellipses.
Reads the file with the ``mcap`` reader and the ``mcap_ros2`` decoder only (no ROS).
"""

from __future__ import annotations

import math
import pathlib
import re
import sys
from typing import TYPE_CHECKING, cast

import numpy as np

from maslam_robot import entries

from .outputs import CHI2_2DOF_95, _ellipse_points

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

GROUND_TRUTH = "/testbed/ground_truth"
_FUSED = re.compile(r"^/robot(\d+)/fused_state$")
ARROW = 0  # visualization_msgs/Marker.ARROW


def _array(values, dtype):
    if isinstance(values, (bytes, bytearray)):
        return np.frombuffer(bytes(values), dtype=dtype).copy()
    return np.asarray(values, dtype=dtype)


def _map_of(msg):
    """(x, P, ids, kinds) of a decoded MapState; ValueError on inconsistent sizes."""
    x = _array(msg.x, np.float64)
    ids = _array(msg.ids, np.int64)
    kinds = _array(msg.kinds, np.uint8)
    P = _array(msg.covariance, np.float64)
    n = x.size
    if n != entries.state_dim(ids.size) or kinds.size != ids.size or P.size != n * n:
        raise ValueError(f"inconsistent MapState: {n} values, {ids.size} ids, {P.size} covariance")
    return x, P.reshape(n, n), ids, kinds


def _truth_of(msg) -> dict:
    """robot id -> true (x, y, heading) in the world from a ground-truth MarkerArray."""
    out = {}
    for mk in msg.markers:
        if mk.ns == "robots" and int(mk.type) == ARROW:
            q = mk.pose.orientation
            out[int(mk.id)] = (
                float(mk.pose.position.x),
                float(mk.pose.position.y),
                2.0 * math.atan2(float(q.z), float(q.w)),
            )
    return out


def read_run(mcap_path, robot_ids) -> list:
    """One entry per ground-truth message (one per round), in time order:
    ``{"truth": {rid: pose}, "maps": {rid: (x, P, ids, kinds) or None}}``; a robot's map is
    its last fused_state received before that round's ground truth."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    wanted = {int(r) for r in robot_ids}
    topics = [GROUND_TRUTH] + [f"/robot{r}/fused_state" for r in sorted(wanted)]
    latest = {r: None for r in wanted}
    rounds = []
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            if channel.topic == GROUND_TRUTH:
                rounds.append({"truth": _truth_of(msg), "maps": dict(latest)})
                continue
            m = _FUSED.match(channel.topic)
            if m and int(m.group(1)) in wanted:
                latest[int(m.group(1))] = _map_of(msg)
    return rounds


def _frame_indices(n: int, max_frames: int) -> list:
    if n <= max_frames:
        return list(range(n))
    picks = np.round(np.linspace(0, n - 1, max(int(max_frames), 2))).astype(int)
    return sorted(set(picks.tolist()))  # the first and the last round always


def animate_mcap(
    mcap_path, world, out_path, max_frames: int = 150, dpi: int = 100, frame_ms: int = 100
) -> dict:
    """Write an animated GIF of the run recorded in ``mcap_path``. Returns
    ``{"frames", "rounds", "bytes"}``; ValueError if the file has no ground truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from PIL import Image

    robot_ids = [spec.id for spec in world.robots]
    rounds = read_run(mcap_path, robot_ids)
    if not rounds:
        raise ValueError(f"{mcap_path}: no {GROUND_TRUTH} messages, nothing to animate")
    starts = {spec.id: np.asarray(spec.start, dtype=float) for spec in world.robots}

    # Paths up to each round, from the start: true from the ground truth, estimated from
    # the fused poses (row k + 1 is after round k).
    true_path = {
        r: np.array([starts[r]] + [k["truth"].get(r, (np.nan,) * 3)[:2] for k in rounds])
        for r in robot_ids
    }
    est_path = {
        r: np.array(
            [starts[r]]
            + [
                (k["maps"][r][0][:2] + starts[r]) if k["maps"][r] is not None else (np.nan, np.nan)
                for k in rounds
            ]
        )
        for r in robot_ids
    }

    xmin, ymin, xmax, ymax = world.bounds
    width = 7.0
    height = min(max(width * (ymax - ymin) / max(xmax - xmin, 1e-9), 3.0), 9.0) + 0.9
    fig, ax = plt.subplots(figsize=(width, height), dpi=dpi)
    ax.plot([xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], "k-", lw=1.5)
    for lm in world.landmarks:
        if lm.shape == "circle":
            ax.add_patch(plt.Circle(lm.point, lm.radius, color="0.7", zorder=1))
        else:
            ax.plot(
                [lm.start[0], lm.end[0]],
                [lm.start[1], lm.end[1]],
                "-",
                color="0.55",
                lw=3,
                zorder=1,
            )
        ax.plot(*lm.point, "+", color="0.3", ms=5, zorder=2)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    color = {spec.id: colors[n % len(colors)] for n, spec in enumerate(world.robots)}
    pad = 0.5
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m] (world)")
    handles = [Line2D([], [], color=color[r], lw=1.5, label=f"robot {r}") for r in robot_ids]
    handles += [
        Line2D([], [], color="k", lw=1, label="true"),
        Line2D([], [], color="k", lw=1, ls="--", label="estimated, 95 %"),
    ]
    # Legend under the axes, where nothing moves (a legend is slow to draw every frame).
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    title = ax.set_title(" ")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    title.set_animated(True)

    # One animated artist per robot and kind of thing; each frame sets their data and
    # draws them over the static background (blitting: ~10x faster than a full redraw).
    def line(r, *fmt, **kw):
        return ax.plot([], [], *fmt, color=color[r], animated=True, **kw)[0]

    art = {
        r: {
            "true_path": line(r, "-", lw=0.8, alpha=0.5),
            "est_path": line(r, "--", lw=0.8, alpha=0.7),
            "lm_ell": line(r, "-", lw=0.8),
            "lm": line(r, "x", ms=5, ls="none"),
            "org_ell": line(r, ":", lw=0.8),
            "org": line(r, "s", ms=4, mfc="none", ls="none"),
            "true_pos": line(r, "o", ms=6, zorder=5),
            "true_dir": line(r, "-", lw=2, zorder=5),
            "pose_ell": line(r, "--", lw=0.8),
            "pose": line(r, "o", ms=7, mfc="none", zorder=6),
            "pose_dir": line(r, "--", lw=1.2, zorder=6),
        }
        for r in robot_ids
    }
    fig.canvas.draw()
    # matplotlib.use("Agg") above: the canvas is an Agg one
    background = cast("FigureCanvasAgg", fig.canvas).copy_from_bbox(fig.bbox)

    def joined(parts):  # polylines separated by NaN rows: one artist draws them all
        if not parts:
            return [], []
        pts = np.concatenate([np.vstack([p, [np.nan, np.nan]]) for p in parts])
        return pts[:, 0], pts[:, 1]

    arrow = 0.03 * max(xmax - xmin, ymax - ymin)  # m, length of a heading line

    def heading(p, phi):
        return [p[0], p[0] + arrow * math.cos(phi)], [p[1], p[1] + arrow * math.sin(phi)]

    frames = []
    for k in _frame_indices(len(rounds), max_frames):
        snap = rounds[k]
        for r in robot_ids:
            a, s = art[r], starts[r]
            a["true_path"].set_data(true_path[r][: k + 2, 0], true_path[r][: k + 2, 1])
            a["est_path"].set_data(est_path[r][: k + 2, 0], est_path[r][: k + 2, 1])
            t = snap["truth"].get(r)
            a["true_pos"].set_data(*(([t[0]], [t[1]]) if t else ([], [])))
            a["true_dir"].set_data(*(heading(t, t[2]) if t else ([], [])))
            M = snap["maps"][r]
            lm_ell, lm, org_ell, org = [], [], [], []
            if M is not None:
                x, P, _, kinds = M
                for i, kind in enumerate(kinds.tolist()):
                    if kind == entries.SIGHTING:
                        continue
                    sl = entries.entry_slice(i)
                    centre = x[sl] + s
                    ell = _ellipse_points(centre, P[sl, sl], k=CHI2_2DOF_95, n=32)
                    if kind == entries.ORIGIN:
                        org_ell.append(ell)
                        org.append(centre)
                    else:
                        lm_ell.append(ell)
                        lm.append(centre)
                pose = x[:2] + s
                a["pose_ell"].set_data(
                    *joined([_ellipse_points(pose, P[:2, :2], k=CHI2_2DOF_95, n=32)])
                )
                a["pose"].set_data([pose[0]], [pose[1]])
                a["pose_dir"].set_data(*heading(pose, x[2]))
            else:
                for name in ("pose_ell", "pose", "pose_dir"):
                    a[name].set_data([], [])
            a["lm_ell"].set_data(*joined(lm_ell))
            a["org_ell"].set_data(*joined(org_ell))
            a["lm"].set_data(*(np.array(lm).T if lm else ([], [])))
            a["org"].set_data(*(np.array(org).T if org else ([], [])))
        title.set_text(f"{world.name}: round {k + 1}/{len(rounds)}")
        cast("FigureCanvasAgg", fig.canvas).restore_region(background)
        for r in robot_ids:
            for artist in art[r].values():
                ax.draw_artist(artist)
        fig.draw_artist(title)
        rgb = np.asarray(cast("FigureCanvasAgg", fig.canvas).buffer_rgba())[..., :3]
        frames.append(Image.fromarray(rgb).quantize(colors=64, method=Image.Quantize.FASTOCTREE))
    plt.close(fig)

    out = pathlib.Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    durations = [frame_ms] * len(frames)
    durations[-1] = max(frame_ms, 2000)  # hold the last frame
    frames[0].save(
        out, save_all=True, append_images=frames[1:], duration=durations, loop=0, optimize=False
    )
    return {"frames": len(frames), "rounds": len(rounds), "bytes": out.stat().st_size}


def write_run_animation(mcap_path, world, out_path, max_frames: int = 150) -> bool:
    """:func:`animate_mcap` for the CLI: a failure is one line on stderr, not a traceback."""
    try:
        animate_mcap(mcap_path, world, out_path, max_frames=max_frames)
        return True
    except Exception as exc:  # noqa: BLE001 - the run's other outputs stay valid
        print(f"maslam: could not write {out_path}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return False
