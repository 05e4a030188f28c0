"""Robots on separate hosts over lossy links, measured (``tools/multihost.py``).

Each run is a fresh lab (:class:`maslam_testbed.netlab.NetLab`): the testbed in a
namespace of its own on a clean link, each robot in its own behind a user-space link of
the given one-way delay and loss (each direction), every host started with
``./maslam run --role ...`` from one set of parameter files (``--params-only`` first),
discovery ``subnet``, the project's Fast DDS profile. Its summary is compared with the
in-process run of the same world, seed and parameters (concurrent exchanges and the
derived exchange timeout, as every multi-host robot has them): the final estimates of
every robot must agree to 1e-9 (:func:`estimate_differences`).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import time
from typing import Optional

from .netlab import LinkSpec, NetLab

TOP = pathlib.Path(os.environ.get("MASLAM_TOP", pathlib.Path(__file__).resolve().parents[3]))
LAB_DOMAIN = 42  # inside the lab's own namespaces: no other DDS participant can be there


def parse_link(text: str) -> LinkSpec:
    """``clean``, or ``<delay>ms/<loss>%`` (one way, each direction), e.g. ``20ms/5%``."""
    if text == "clean":
        return LinkSpec(0.0, 0.0)
    delay, sep, loss = text.partition("/")
    if not sep or not delay.endswith("ms") or not loss.endswith("%"):
        raise ValueError(f"expected clean or <delay>ms/<loss>%, got {text!r}")
    spec = LinkSpec(float(delay[:-2]) / 1000.0, float(loss[:-1]) / 100.0)
    if spec.delay < 0 or not 0.0 <= spec.loss < 1.0:
        raise ValueError(f"delay must be >= 0 and loss in [0, 100) %, got {text!r}")
    return spec


def link_name(link: LinkSpec) -> str:
    return f"{1000 * link.delay:g}ms/{100 * link.loss:g}%"


def estimates(summary: dict) -> dict:
    """Every number of the final estimates' evaluation, by a stable key."""
    out = {}
    for r in summary["robots"]:
        rid = r["id"]
        out[f"{rid}.pose_xy"] = r["pose_error"]["xy"]
        out[f"{rid}.heading"] = r["pose_error"]["heading"]
        out[f"{rid}.rmse"] = r["landmark_rmse"]
        out[f"{rid}.nees_pose"] = r["nees"]["pose"]
        out[f"{rid}.nees_lm"] = r["nees"]["landmarks"]
        for o in r["origins"]:
            out[f"{rid}.origin{o['of']}"] = o["error"]
            out[f"{rid}.origin{o['of']}.nees"] = o["nees"]
        out[f"{rid}.known"] = r["landmarks_known"]
        out[f"{rid}.bytes"] = r["exchanges"]["bytes_received"]
    return out


def estimate_differences(a: dict, b: dict) -> dict:
    """``{key: |a - b|}`` of two summaries' estimates (a key in one only: inf)."""
    ea, eb = estimates(a), estimates(b)
    out = {}
    for k in sorted(set(ea) | set(eb)):
        if k not in ea or k not in eb or ea[k] is None or eb[k] is None:
            out[k] = 0.0 if ea.get(k) == eb.get(k) else float("inf")
        else:
            out[k] = abs(float(ea[k]) - float(eb[k]))
    return out


def reference_summary(world, seed: int, rounds: int, out: pathlib.Path) -> dict:
    """The in-process run with the multi-host robots' parameters."""
    from .cli import run_in_process_cmd
    from .ros.hosts import derived_timeouts, multihost_overrides

    overrides = {"fusion": "exact", **multihost_overrides(derived_timeouts(world, rounds))}
    return run_in_process_cmd(
        world, seed, rounds, out, overrides, progress=False, coverage_stop=1.0
    )


def multihost_run(
    world_path,
    seed: int,
    rounds: int,
    link: LinkSpec,
    out: pathlib.Path,
    lab_seed: int = 0,
    timeout: float = 3600.0,
    discovery: str = "subnet",
) -> dict:
    """One multi-host run in a fresh lab: its summary, exit status, wall time and what
    crossed the links (the forwarder's counts). ``discovery`` ``static``: each host is
    given the others' addresses (``--peers``)."""
    from .ros.hosts import derived_timeouts
    from .world import load_world

    world = load_world(world_path)
    maslam = str(TOP / "maslam")
    common = ["--world", str(world_path), "--out", str(out), "--seed", str(seed)]
    common += ["--rounds", str(rounds), "--domain", str(LAB_DOMAIN), "--discovery", discovery]
    common += ["--coverage-stop", "1"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").unlink(missing_ok=True)
    env = dict(os.environ)
    subprocess.run(
        [maslam, "run", *common, "--params-only"], check=True, env=env, stdout=subprocess.DEVNULL
    )
    lossy = link.delay > 0 or link.loss > 0
    with NetLab(seed=lab_seed) as lab:
        lab.add_host("testbed")
        for rid in world.robot_ids:
            lab.add_host(f"robot{rid}", link if lossy else None)
        lab.start_links()

        def peers(host):
            if discovery != "static":
                return []
            others = [lab.address(h) for h in lab.hosts if h != host]
            return ["--peers", ";".join(others)]

        robots = {}
        for rid in world.robot_ids:
            robots[rid] = lab.popen(
                f"robot{rid}",
                [maslam, "run", *common, "--role", f"robot:{rid}", *peers(f"robot{rid}")],
                env=env,
                stdout=subprocess.DEVNULL,
            )
        t0 = time.monotonic()
        with open(out / "testbed.stderr", "w") as err:
            tb = lab.popen(
                "testbed",
                [maslam, "run", *common, "--role", "testbed", *peers("testbed")],
                env=env,
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
            )
            text, _ = tb.communicate(timeout=timeout)
        wall = time.monotonic() - t0
        # each robot's host ends by itself, exit_after_report after its report
        grace = derived_timeouts(world, rounds).report + 30.0
        robot_status = {}
        for rid, proc in robots.items():
            try:
                left = t0 + wall + grace - time.monotonic()
                robot_status[rid] = proc.wait(timeout=max(0.0, left))
            except subprocess.TimeoutExpired:
                robot_status[rid] = None  # still running: the lab stops it
    path = out / "summary.json"
    summary: Optional[dict] = json.loads(path.read_text()) if path.exists() else None
    return {
        "summary": summary,
        "status": tb.returncode,
        "output": text,
        "wall_s": wall,
        "robot_status": robot_status,
        "link": lab.stats,
    }


def row(name: str, run: dict, reference: dict) -> dict:
    s = run["summary"]
    if s is None:
        return {"link": name, "status": run["status"], "completed": False}
    diffs = estimate_differences(s, reference)
    return {
        "link": name,
        "status": run["status"],
        "completed": True,
        "health": s["health"]["status"],
        "lost_robots": len(s["health"]["lost_robots"]),
        "missed_turns": int(s["health"]["turn_failures"]),
        "exchange_timeouts": sum(r["exchanges"]["timeouts"] for r in s["robots"]),
        "max_estimate_difference": max(diffs.values()) if diffs else 0.0,
        "s_per_round": s["wall_s"] / max(1, s["rounds"]),
        "frames": run["link"].get("frames"),
        "dropped": run["link"].get("dropped"),
        "link_bytes": run["link"].get("bytes"),
        "largest_frame": run["link"].get("largest"),
    }


def run_bench(world_path, seed: int, rounds: int, links: list, out: pathlib.Path, progress=print):
    """One multi-host run per link setting, each against the in-process reference; the
    ratio of each one's time per round to the first setting's (the clean link)."""
    from .world import load_world

    world = load_world(world_path)
    reference = reference_summary(world, seed, rounds, out / "in-process")
    rows = []
    for i, text in enumerate(links):
        link = parse_link(text)
        run = multihost_run(world_path, seed, rounds, link, out / f"link{i}", lab_seed=seed)
        r = row(link_name(link), run, reference)
        rows.append(r)
        progress(format_row(r))
    base = rows[0].get("s_per_round")
    for r in rows:
        if base and r.get("s_per_round") is not None:
            r["ratio_to_first"] = r["s_per_round"] / base
    return {"world": str(world_path), "seed": seed, "rounds": rounds, "rows": rows}


HEADER = (
    f"{'link':>12} {'status':>6} {'lost':>4} {'missed':>6} {'timeouts':>8} "
    f"{'max diff':>9} {'s/round':>8} {'ratio':>6} {'dropped/frames':>15} {'MB':>6}"
)


def format_row(r: dict) -> str:
    if not r.get("completed"):
        return f"{r['link']:>12} {r['status']:>6} did not complete"
    ratio = r.get("ratio_to_first")
    if r["frames"] is None:  # a clean veth link: nothing forwarded by us, nothing counted
        r = {**r, "frames": "-", "dropped": "-", "link_bytes": float("nan")}
    return (
        f"{r['link']:>12} {r['status']:>6} {r['lost_robots']:>4} {r['missed_turns']:>6} "
        f"{r['exchange_timeouts']:>8} {r['max_estimate_difference']:>9.1e} "
        f"{r['s_per_round']:>8.3f} {'' if ratio is None else f'{ratio:.2f}':>6} "
        f"{r['dropped']:>7}/{r['frames']:<7} {r['link_bytes'] / 1e6:>6.2f}"
    )


def format_table(result: dict) -> str:
    lines = [f"{result['world']}, seed {result['seed']}, {result['rounds']} rounds", HEADER]
    return "\n".join(lines + [format_row(r) for r in result["rows"]])
