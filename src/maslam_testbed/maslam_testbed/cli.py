"""``maslam``: the user's entry point (``./maslam --help``).

Subcommands: ``run`` (a world, over DDS or in-process), ``montecarlo`` (consistency),
``bench`` (filter speed), ``demo`` (the showcase), ``test`` (the test suite).
Bad arguments and bad world files end with a one-line message and exit status 2.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import pathlib
import signal
import subprocess
import sys
import time

import yaml

TOP = pathlib.Path(os.environ.get("MASLAM_TOP", pathlib.Path.cwd()))


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # exit 2 with one line, no traceback, as argparse does
        self.print_usage(sys.stderr)
        self.exit(2, f"maslam: error: {message}\n")


def _checked(cast, ok, expected):
    """An argparse type: ``cast(text)`` that must satisfy ``ok``, else "expected ..."."""
    def parse(text):
        try:
            v = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return v
    return parse


_positive_int = _checked(int, lambda v: v > 0, "a positive integer")
_nonneg_int = _checked(int, lambda v: v >= 0, "an integer >= 0")
_fraction = _checked(float, lambda v: 0.0 < v <= 1.0, "a number in (0, 1]")


def executable(package: str, name: str) -> str:
    """Resolve an executable the way ``ros2 run`` does: ament index prefix, lib/<pkg>/<exe>."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise UsageError(f"package {package!r} not found: is install/setup.bash sourced?")
    path = pathlib.Path(prefix) / "lib" / package / name
    if not os.access(path, os.X_OK):
        raise UsageError(f"executable {path} not found")
    return str(path)


def fusion_overrides(args) -> dict:
    fusion = "none" if getattr(args, "no_share", False) else args.fusion
    return {"fusion": fusion}


def load(world_path):
    from .world import load_world
    return load_world(world_path)


def write_params(out: pathlib.Path, world, overrides: dict, seed: int, rounds: int,
                 progress: bool = True, coverage_stop: float = 1.0, per_robot: dict | None = None):
    """Parameter files of a run; ``per_robot[id]`` overrides one robot's parameters."""
    from .runner import robot_parameters
    pdir = out / "params"
    pdir.mkdir(parents=True, exist_ok=True)
    robots = {f"/robot{spec.id}/slam_robot": {"ros__parameters": robot_parameters(
        world, spec, {**(overrides or {}), **(per_robot or {}).get(spec.id, {})})}
        for spec in world.robots}
    (pdir / "robots.yaml").write_text(yaml.safe_dump(robots, sort_keys=True))
    testbed = {"/testbed": {"ros__parameters": {
        "world_file": str(pathlib.Path(world.path).resolve()), "seed": int(seed),
        "rounds": int(rounds), "out_dir": str(out.resolve()), "progress": bool(progress),
        "coverage_stop": float(coverage_stop)}}}
    (pdir / "testbed.yaml").write_text(yaml.safe_dump(testbed, sort_keys=True))
    return pdir


def robot_command(world_spec, pdir: pathlib.Path, extra_args=()) -> list:
    """Command line of one robot process: ``ros2 run``'s executable, its namespace, the
    default parameters and the per-run file (later files override earlier ones)."""
    cmd = [executable("maslam_robot", "slam_robot"), "--ros-args", "-r",
           f"__ns:=/robot{world_spec.id}"]
    defaults = TOP / "config" / "robot.yaml"
    if defaults.exists():
        cmd += ["--params-file", str(defaults)]
    return cmd + ["--params-file", str(pdir / "robots.yaml")] + list(extra_args)


def start_robots(world, pdir: pathlib.Path, logs: pathlib.Path, extra_args=()) -> dict:
    """One process per robot, output to ``logs/robot<id>.log``; ``{id: Popen}``."""
    robots = {}
    for spec in world.robots:
        with open(logs / f"robot{spec.id}.log", "w") as log:
            robots[spec.id] = subprocess.Popen(robot_command(spec, pdir, extra_args),
                                               stdout=log, stderr=subprocess.STDOUT)
    return robots


def run_dds(world, seed, rounds, out: pathlib.Path, overrides: dict, progress=True,
            robot_extra_args=None, record: bool = True, coverage_stop: float = 1.0) -> dict:
    """One process for the testbed and one per robot, over DDS. Returns the summary.

    With ``record`` a recorder process, subscribed before the others start, writes every
    topic of the run to ``<out>/run.mcap``, animated afterwards as ``<out>/run.gif``."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    out.mkdir(parents=True, exist_ok=True)
    pdir = write_params(out, world, overrides, seed, rounds, progress, coverage_stop)
    testbed_exe = executable("maslam_testbed", "testbed")
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    recorder, mcap_path = None, out / "run.mcap"
    if record:
        from .recorder import start_recorder
        try:
            recorder = start_recorder(executable("maslam_testbed", "recorder"), mcap_path,
                                      [spec.id for spec in world.robots], pdir,
                                      logs / "recorder.log")
        except RuntimeError as exc:
            raise UsageError(str(exc))
    robots = []
    try:
        robots = list(start_robots(world, pdir, logs, robot_extra_args or ()).values())
        if recorder is not None:
            # A message published before the recorder has matched its publisher is lost:
            # the robots publish from their first turn on, so the testbed, which gives
            # the turns, starts only once the recorder has seen every robot's topics.
            from .recorder import robot_published_topics
            if not recorder.wait_matched(robot_published_topics(world.robot_ids), 60.0):
                print("maslam: the recorder has not seen every robot's topics; the recording "
                      "may miss their first messages", file=sys.stderr)
        tb_log = open(logs / "testbed.log", "w")
        testbed = subprocess.Popen(
            [testbed_exe, "--ros-args", "--params-file", str(pdir / "testbed.yaml")],
            stdout=tb_log, stderr=None if progress else tb_log)
        code = testbed.wait()
    finally:
        for p in robots:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10
        for p in robots:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
        if recorder is not None:
            recorder_code = recorder.stop()
    if code != 0:
        raise UsageError(f"testbed exited with status {code}; see {logs}/testbed.log")
    if recorder is not None:
        if recorder_code != 0:
            print(f"maslam: the recorder exited with status {recorder_code}; see "
                  f"{logs}/recorder.log", file=sys.stderr)
        else:
            from .animate import write_run_animation
            write_run_animation(mcap_path, world, out / "run.gif")
    return json.loads((out / "summary.json").read_text())


def run_in_process_cmd(world, seed, rounds, out: pathlib.Path, overrides: dict, progress=True,
                       coverage_stop: float = 1.0):
    from .outputs import Progress, write_outputs
    from .runner import build_summary, core_result, run_in_process
    bar = Progress(rounds, enabled=progress)
    t0 = time.monotonic()
    loop, cores = run_in_process(world, seed, rounds, overrides, progress=bar,
                                 coverage_stop=coverage_stop)
    bar.close()
    wall = time.monotonic() - t0
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, rounds, "in-process", wall, loop, results)
    write_outputs(out, summary, world, loop, results)
    return summary


class DdsProcesses:
    """The processes of a DDS run started by :func:`start_dds` (for fault tests)."""

    def __init__(self, testbed, robots: dict, logs: pathlib.Path):
        self.testbed, self.robots, self.logs = testbed, robots, logs

    def stop(self, timeout: float = 10.0) -> dict:
        """SIGINT every live process, SIGKILL what is left after ``timeout``; exit codes."""
        procs = {"testbed": self.testbed, **{f"robot{r}": p for r, p in self.robots.items()}}
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for p in procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return {name: p.returncode for name, p in procs.items()}


def start_dds(world, seed, rounds, out: pathlib.Path, overrides: dict,
              testbed_params: dict | None = None, per_robot: dict | None = None) -> DdsProcesses:
    """Start the processes of a DDS run as :func:`run_dds` does, without waiting for them.

    ``testbed_params`` (e.g. ``turn_timeout``) go to the testbed in a second parameter
    file. The caller waits, kills, stops (:meth:`DdsProcesses.stop`) and reads
    ``<out>/summary.json``; no recording.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    out.mkdir(parents=True, exist_ok=True)
    pdir = write_params(out, world, overrides, seed, rounds, progress=False, per_robot=per_robot)
    extra = pdir / "testbed_extra.yaml"
    extra.write_text(yaml.safe_dump({"/testbed": {"ros__parameters": dict(testbed_params or {})}}))
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    robots = start_robots(world, pdir, logs)
    cmd = [executable("maslam_testbed", "testbed"), "--ros-args", "--params-file",
           str(pdir / "testbed.yaml")]
    if testbed_params:
        cmd += ["--params-file", str(extra)]
    with open(logs / "testbed.log", "w") as log:
        testbed = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    return DdsProcesses(testbed, robots, logs)


def cmd_run(args):
    from .outputs import format_table
    world = load(args.world)
    out = pathlib.Path(args.out)
    overrides = fusion_overrides(args)
    names = ["summary.json", "map.png", "coverage.png", "run.mcap", "run.gif"]
    for n in names:  # a reused folder must not show an earlier run's files as this one's
        (out / n).unlink(missing_ok=True)
    if args.in_process:
        summary = run_in_process_cmd(world, args.seed, args.rounds, out, overrides,
                                     coverage_stop=args.coverage_stop)
    else:
        summary = run_dds(world, args.seed, args.rounds, out, overrides,
                          coverage_stop=args.coverage_stop, record=not args.no_record)
    print(format_table(summary))
    if summary["rounds"] < summary.get("rounds_requested", summary["rounds"]):
        print(f"stopped after {summary['rounds']} rounds: the robots have seen "
              f"{100 * summary['world_coverage']:.1f} % of the free area")
    elif "world_coverage" in summary:
        print(f"the robots have seen {100 * summary['world_coverage']:.1f} % of the free area")
    written = [str(out / n) for n in names if (out / n).exists()]
    print("wrote " + ", ".join(written))
    return 0


def cmd_montecarlo(args):
    from .montecarlo import run_montecarlo
    world = load(args.world)
    result = run_montecarlo(world, args.runs, args.rounds, args.seed, pathlib.Path(args.out),
                            fusion_overrides(args))
    print(result["text"])
    return 0


def cmd_bench(args):
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result, text = {}, []
    if args.section in ("filter", "all"):
        from maslam_robot.bench import format_table, run_filter_bench
        result["filter"] = run_filter_bench(quick=args.quick)
        text.append(format_table(result["filter"]))
    if args.section in ("coverage", "all"):
        from .coverage_bench import format_coverage_table, run_coverage_bench
        world = load(TOP / "config" / "worlds" / "courtyard.yaml")
        result["coverage"] = run_coverage_bench(world, seeds=(0,) if args.quick else (0, 1, 2))
        text.append(format_coverage_table(result["coverage"]))
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    print("\n\n".join(text))
    print(f"wrote {out / 'bench.json'}")
    return 0


def cmd_demo(args):
    # Three robots explore the courtyard together, one process each, over DDS.
    args.world = str(TOP / "config" / "worlds" / "courtyard.yaml")
    args.in_process = False
    args.fusion, args.no_share = "exact", False
    args.coverage_stop = 0.95
    args.no_record = False
    print(f"MASLAM demo: {args.world}, {args.rounds} rounds, one process per robot over DDS")
    return cmd_run(args)


def cmd_test(args):
    cmd = [sys.executable, "-m", "pytest", str(TOP / "tests"), "-q"] + list(args.pytest_args)
    return subprocess.call(cmd, cwd=TOP)


def build_parser():
    p = _Parser(prog="maslam", description="MASLAM: multi-robot EKF-SLAM on ROS 2 Jazzy.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def fusion_flags(sp):
        sp.add_argument("--fusion", choices=["exact", "naive"], default="exact",
                        help="map fusion policy (default exact: consistent; naive: the paper's)")
        sp.add_argument("--no-share", action="store_true", help="robots exchange nothing")

    r = sub.add_parser("run", help="run a world and write summary.json and map.png")
    r.add_argument("--world", required=True, help="world YAML file")
    r.add_argument("--seed", type=_nonneg_int, default=0)
    r.add_argument("--rounds", type=_positive_int, default=100)
    r.add_argument("--out", default="runs/latest")
    r.add_argument("--in-process", action="store_true", help="run without ROS, same numbers")
    r.add_argument("--no-record", action="store_true",
                   help="DDS mode: do not record run.mcap / run.gif")
    r.add_argument("--coverage-stop", type=_fraction, default=0.95,
                   help="worlds with exploring robots: stop when the robots have truly seen "
                        "this fraction of the free area (default 0.95; 1 = never)")
    fusion_flags(r)
    r.set_defaults(func=cmd_run)

    m = sub.add_parser("montecarlo", help="seeded runs in-process; NEES/NIS consistency")
    m.add_argument("--world", required=True)
    m.add_argument("--runs", type=_positive_int, default=50)
    m.add_argument("--rounds", type=_positive_int, default=500)
    m.add_argument("--seed", type=_nonneg_int, default=0)
    m.add_argument("--out", default="runs/montecarlo")
    fusion_flags(m)
    m.set_defaults(func=cmd_montecarlo)

    b = sub.add_parser("bench", help="filter speed vs dense references; exploration speed-up")
    b.add_argument("--quick", action="store_true", help="fewer sizes and seeds")
    b.add_argument("--section", choices=["filter", "coverage", "all"], default="all",
                   help="filter: EKF speed and memory; coverage: collaborative exploration")
    b.add_argument("--out", default="runs/bench")
    b.set_defaults(func=cmd_bench)

    d = sub.add_parser("demo", help="the showcase: the multi-robot world over DDS")
    d.add_argument("--rounds", type=_positive_int, default=150)
    d.add_argument("--seed", type=_nonneg_int, default=0)
    d.add_argument("--out", default="runs/latest")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("test", help="run the test suite (pytest)")
    t.add_argument("pytest_args", nargs=argparse.REMAINDER)
    t.set_defaults(func=cmd_test)
    return p


def main(argv=None):
    from .world import WorldError
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (WorldError, UsageError) as exc:
        print(f"maslam: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
