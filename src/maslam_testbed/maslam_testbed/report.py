"""report.html: one self-contained page of a run or a Monte Carlo, that opens from disk.

What goes in (each only when the run wrote it):

- a run (``./maslam run``, DDS or in-process, and ``./maslam demo``): the run's table
  (world, seed, rounds played and asked, mode, domain, run id, wall time, coverage,
  bandwidth, health: status, lost robots, failed turns, refused messages), one row per
  robot (pose error, landmarks, landmark RMSE, NEES per dimension, collisions, coverage,
  exchanges, failed turns, refusals, and each estimated origin with its error, NEES and
  how it was learned), all from ``summary.json``; then ``map.png``, ``coverage.png`` and
  ``run.gif``;
- a Monte Carlo (``./maslam montecarlo``): one row per series of ``consistency.json``
  (pose, landmarks, map, origins, NIS: steps, fraction inside, above and below the 95 %
  bounds, mean ANEES, median bounds, verdict), the final errors per robot, and
  ``consistency.png`` (each series' ANEES with its bounds).

Self-contained: images are embedded as ``data:`` URIs, the style is inline, there is no
script and nothing is fetched (a ``Content-Security-Policy`` meta tag forbids it, so a
page opened from disk or mailed on shows the same). Every string taken from the run is
escaped (:func:`html.escape`): world names and file paths are the user's.

Each number cell carries the exact value it shows in ``data-value`` (``repr`` of the
float), so a reader (or ``tests/test_report.py``) can check the page against
``summary.json`` without re-parsing rounded text. Pure: reads files, writes one; no
matplotlib, no ROS.
"""

from __future__ import annotations

import base64
import html
import json
import math
import pathlib

REPORT_NAME = "report.html"
# (file, title, caption) of the images of a run, in page order
RUN_IMAGES = (
    (
        "map.png",
        "Map",
        "Truth in grey; per robot its true path (solid), estimated path (dashed), fused "
        "map with 95 % ellipses, estimated origins of the others, and the area it believes "
        "it has seen (shaded).",
    ),
    (
        "coverage.png",
        "Coverage",
        "Fraction of the free area the testbed saw each robot cover, and all together.",
    ),
    (
        "gather.png",
        "Gathering",
        "Per task: robots that know it, have committed and are truly within its radius "
        "over the rounds; the true paths, dotted before each robot learned it.",
    ),
    ("run.gif", "The run", "One frame per round, from run.mcap (DDS runs with a recording)."),
)
MC_IMAGES = (
    (
        "consistency.png",
        "Consistency",
        "Per series the ANEES (average NEES over the runs, per dimension; ANIS for the NIS) "
        "and its two-sided 95 % chi-square bounds.",
    ),
)
MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".svg": "image/svg+xml"}

STYLE = """
body{font-family:sans-serif;margin:1.5em auto;max-width:1250px;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}
th,td{border:1px solid #bbb;padding:0.2em 0.5em;text-align:left;vertical-align:top}
th{background:#eee}td.num{text-align:right;font-variant-numeric:tabular-nums}
.bad{color:#a00;font-weight:bold}.ok{color:#070}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #ccc}
figcaption{font-size:0.85em;color:#555}td.wide{min-width:18em}
"""


def esc(value) -> str:
    """Text from the run, safe in an element or a quoted attribute."""
    return html.escape(str(value), quote=True)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def num(value, fmt: str = ".3f") -> str:
    """A number cell: the value shown with ``fmt``, exactly in ``data-value``; "-" for
    none or not finite."""
    if not _is_number(value) or (isinstance(value, float) and not math.isfinite(value)):
        return '<td class="num">-</td>'
    shown = format(value, "d" if isinstance(value, int) else fmt)
    return f'<td class="num" data-value="{esc(repr(value))}">{esc(shown)}</td>'


def _fmt(value, fmt: str) -> str:
    return format(value, fmt) if _is_number(value) else "-"


def text(value) -> str:
    return f"<td>{esc(value)}</td>"


def _per_dim(value, dof):
    return value / dof if _is_number(value) and _is_number(dof) and dof > 0 else None


def _table(table_id: str, head, rows) -> str:
    ths = "".join(f"<th>{esc(h)}</th>" for h in head)
    trs = "\n".join(f'<tr data-key="{esc(key)}">{cells}</tr>' for key, cells in rows)
    return f'<table id="{esc(table_id)}">\n<tr>{ths}</tr>\n{trs}\n</table>'


def run_table(summary: dict) -> str:
    """The run as a whole: one row per field (``data-key`` the summary.json key)."""
    health = summary.get("health") or {}
    bw = summary.get("bandwidth") or {}
    refused = health.get("refused") or {}
    rows = [
        ("world", text(summary.get("world", "-"))),
        ("world_file", text(summary.get("world_file", "-"))),
        ("seed", num(summary.get("seed"))),
        ("rounds", num(summary.get("rounds"))),
        ("rounds_requested", num(summary.get("rounds_requested"))),
        ("mode", text(summary.get("mode", "-"))),
        ("domain", num(summary.get("domain"))),
        ("run_id", text(summary.get("run_id") or "-")),
        ("wall_s", num(summary.get("wall_s"), ".1f")),
        ("world_coverage", num(summary.get("world_coverage"), ".4f")),
        ("coverage_overlap", num(summary.get("coverage_overlap"), ".4f")),
        ("bytes_received", num(bw.get("bytes_received"))),
        ("status", text(health.get("status", "-"))),
        ("lost_robots", text(", ".join(str(r) for r in health.get("lost_robots", [])) or "none")),
        ("turn_failures", num(health.get("turn_failures"))),
        (
            "refused",
            text(", ".join(f"{n} {reason}" for reason, n in refused.items() if n) or "none"),
        ),
    ]
    labelled = [(key, f"<th>{esc(key)}</th>{cell}") for key, cell in rows]
    return _table("run", ["field", "value"], labelled)


ROBOT_HEAD = [
    "robot",
    "lost",
    "pose error xy m",
    "heading rad",
    "landmarks",
    "landmark RMSE m",
    "NEES pose / dim",
    "NEES landmarks / dim",
    "NEES map / dim",
    "collisions",
    "coverage own",
    "coverage fused",
    "exchanges answered",
    "turn failures",
    "refused",
    "origins (of: error m, NEES, how)",
]


def robot_rows(summary: dict) -> list:
    rows = []
    for r in summary.get("robots", []):
        pose = r.get("pose_error") or {}
        nees = r.get("nees") or {}
        cov = r.get("coverage") or {}
        ex = r.get("exchanges") or {}
        refused = r.get("refused") or {}
        origins = "; ".join(
            f"O{o.get('of')}: {_fmt(o.get('error'), '.3f')} m, NEES "
            f"{_fmt(o.get('nees'), '.2f')}, {o.get('how', '')}"
            for o in r.get("origins", [])
        )
        lost = bool(r.get("lost"))
        cells = [
            num(r.get("id")),
            f'<td class="{"bad" if lost else "ok"}">{"lost" if lost else "no"}</td>',
            num(pose.get("xy")),
            num(pose.get("heading"), ".4f"),
            num(r.get("landmarks_known")),
            num(r.get("landmark_rmse")),
            num(_per_dim(nees.get("pose"), nees.get("pose_dof")), ".2f"),
            num(_per_dim(nees.get("landmarks"), nees.get("landmarks_dof")), ".2f"),
            num(_per_dim(nees.get("map"), nees.get("map_dof")), ".2f"),
            num(r.get("collisions")),
            num(cov.get("own"), ".3f"),
            num(cov.get("fused"), ".3f"),
            num(ex.get("answered")),
            num(r.get("turn_failures")),
            text(", ".join(f"{n} {k}" for k, n in refused.items() if n) or "none"),
            f'<td class="wide">{esc(origins or "-")}</td>',
        ]
        rows.append((f"robot{r.get('id')}", "".join(cells)))
    return rows


def consistency_rows(consistency: dict) -> list:
    rows = []
    for key, s in (consistency.get("summary") or {}).items():
        lo, hi = (s.get("median_bounds") or [None, None])[:2]
        verdict = str(s.get("verdict", "-"))
        cls = "ok" if verdict == "consistent" else "bad"
        cells = [
            text(key),
            num(s.get("steps")),
            num(s.get("fraction_inside")),
            num(s.get("fraction_above")),
            num(s.get("fraction_below")),
            num(s.get("mean_anees")),
            num(lo),
            num(hi),
            f'<td class="{cls}">{esc(verdict)}</td>',
        ]
        rows.append((key, "".join(cells)))
    return rows


def final_rows(consistency: dict) -> list:
    rows = []
    for key, f in (consistency.get("final") or {}).items():
        cells = [text(key), num(f.get("mean_pose_error_xy")), num(f.get("mean_landmark_rmse"))]
        cells += [num(f.get(k)) for k in ("collisions", "rejected", "timeouts", "turn_failures")]
        rows.append((key, "".join(cells)))
    return rows


def data_uri(path: pathlib.Path) -> str:
    mime = MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def figures(out: pathlib.Path, images) -> str:
    parts = []
    for name, title, caption in images:
        path = out / name
        if not path.is_file():
            continue
        parts.append(
            f'<h2>{esc(title)}</h2>\n<figure><img src="{data_uri(path)}" alt="{esc(name)}" '
            f'data-file="{esc(name)}">\n<figcaption>{esc(name)}: {esc(caption)}'
            "</figcaption></figure>"
        )
    return "\n".join(parts)


def page(title: str, body: str) -> str:
    # No script, no fetch: images come only from data: URIs, the style only from here.
    csp = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n"
        f'<meta http-equiv="Content-Security-Policy" content="{csp}">\n'
        f"<title>{esc(title)}</title>\n<style>{STYLE}</style></head>\n"
        f"<body>\n<h1>{esc(title)}</h1>\n{body}\n</body></html>\n"
    )


def run_report(out: pathlib.Path, summary: dict) -> str:
    health = (summary.get("health") or {}).get("status", "")
    verdict = (
        f'<p class="{"ok" if health == "clean" else "bad"}">Run {esc(health or "unknown")}.</p>'
    )
    body = "\n".join(
        [
            verdict,
            "<h2>Summary</h2>",
            run_table(summary),
            "<h2>Robots</h2>",
            "<p>Errors of each robot's final fused estimate against the truth, in its own "
            "frame; NEES per dimension is about 1 when the filter is consistent.</p>",
            _table("robots", ROBOT_HEAD, robot_rows(summary)),
            figures(out, RUN_IMAGES),
        ]
    )
    title = f"MASLAM run: {summary.get('world', '?')}, seed {summary.get('seed', '?')}"
    return page(title, body)


def montecarlo_report(out: pathlib.Path, consistency: dict) -> str:
    c = consistency
    checks = c.get("checks") or {}
    intro = (
        f"<p>{esc(c.get('runs'))} runs x {esc(c.get('rounds'))} rounds from seed "
        f"{esc(c.get('seed'))}, fusion {esc(c.get('fusion'))}"
        + "".join(f", --set {esc(s)}" for s in c.get("world_set") or ())
        + f", {esc(format(c.get('wall_s', 0.0), '.1f'))} s. Covariance checks over "
        f"{esc(checks.get('steps'))} robot-steps: non-finite {esc(checks.get('nonfinite'))}, "
        f"asymmetric {esc(checks.get('asymmetric'))}, not PSD {esc(checks.get('not_psd'))}."
        "</p>"
    )
    head = ["series", "steps", "inside 95 %", "above", "below", "mean ANEES", "low", "high"]
    body = "\n".join(
        [
            intro,
            "<h2>Consistency</h2>",
            "<p>A series is consistent when its ANEES is inside the two-sided 95 % bounds on "
            "at least 90 % of its steps (low, high: median bounds).</p>",
            _table("consistency", head + ["verdict"], consistency_rows(c)),
            "<h2>Final errors (mean over runs)</h2>",
            _table(
                "final",
                [
                    "robot",
                    "pose error xy m",
                    "landmark RMSE m",
                    "collisions",
                    "rejected",
                    "timeouts",
                    "turn failures",
                ],
                final_rows(c),
            ),
            figures(out, MC_IMAGES),
        ]
    )
    return page(f"MASLAM Monte Carlo: {c.get('world', '?')}", body)


def write_report(out_dir, kind: str = "run") -> pathlib.Path:
    """Write ``<out_dir>/report.html`` from what the run left there: ``kind`` ``run``
    (summary.json and its images) or ``montecarlo`` (consistency.json and its plot)."""
    out = pathlib.Path(out_dir)
    if kind == "run":
        doc = run_report(out, json.loads((out / "summary.json").read_text()))
    elif kind == "montecarlo":
        doc = montecarlo_report(out, json.loads((out / "consistency.json").read_text()))
    else:
        raise ValueError(f"unknown report kind {kind!r} (run or montecarlo)")
    path = out / REPORT_NAME
    path.write_text(doc, encoding="utf-8")
    return path
