"""``maslam``: the user's entry point (``./maslam --help``).

Subcommands: ``run`` (a world, over DDS or in-process), ``montecarlo`` (consistency),
``bench`` (filter speed, exploration, scale), ``world`` (generate a seeded world),
``demo`` (the showcase), ``test`` (the test suite).
Bad arguments and bad world files end with a one-line message and exit status 2; a run
that ended with a robot lost exits 3, one with failed turns or refused messages 4
(:mod:`maslam_testbed.outputs`). A DDS run takes a ROS domain of its own
(:func:`maslam_testbed.ros.launcher.reserved_domain`) unless ``--domain`` chooses one.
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

from maslam_robot.ros.executors import EXECUTORS

from .ros.launcher import TOP, LaunchError


class CommandLineParser(argparse.ArgumentParser):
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
_port = _checked(int, lambda v: 0 <= v <= 65535, "a TCP port in 0-65535")
_nonneg_float = _checked(float, lambda v: v >= 0.0 and v < float("inf"), "a number >= 0")
_domain = _checked(int, lambda v: 0 <= v <= 232, "a ROS domain id in 0-232")


def fusion_overrides(args) -> dict:
    fusion = "none" if getattr(args, "no_share", False) else args.fusion
    return {"fusion": fusion}


def forget_stale_world_file(out: pathlib.Path, args) -> None:
    """Remove ``<out>/world.yaml`` left by an earlier run with ``--set``, unless this run
    wrote it (it has settings) or runs it (``--world <out>/world.yaml``)."""
    from .world_settings import FILE_NAME

    world_file = out / FILE_NAME
    if args.settings or not world_file.exists():
        return
    if world_file.resolve() != pathlib.Path(args.world).resolve():
        world_file.unlink()


def load(world_path, oracle_ids: bool = False, settings=(), out=None):
    """The world file, with ``settings`` (``--set``) applied and checked; with ``out``
    too, the changed world is written to ``<out>/world.yaml`` and read from there (a DDS
    testbed reads that file)."""
    from .world import load_world, with_oracle_ids
    from .world_settings import load_with_settings, write_world

    if settings:
        world, data = load_with_settings(world_path, settings)
        if out is not None:
            world = load_world(write_world(out, data, world_path, settings))
    else:
        world = load_world(world_path)
    return with_oracle_ids(world) if oracle_ids else world


def run_in_process_cmd(
    world,
    seed,
    rounds,
    out: pathlib.Path,
    overrides: dict,
    progress=True,
    coverage_stop: float = 1.0,
    live=None,
):
    """An in-process run; with ``live`` (:class:`maslam_testbed.live.LiveOptions`) served
    over Foxglove's WebSocket protocol while it runs."""
    from .outputs import Progress, add_health, write_outputs
    from .runner import build_summary, core_result, run_in_process

    bar = Progress(rounds, enabled=progress)
    server, on_round = (None, None) if live is None else start_live_in_process(world, live)
    t0 = time.monotonic()
    try:
        loop, cores = run_in_process(
            world,
            seed,
            rounds,
            overrides,
            progress=bar,
            coverage_stop=coverage_stop,
            on_round=on_round,
        )
    finally:
        if server is not None:
            server.stop()  # the live view ends with the run
    bar.close()
    wall = time.monotonic() - t0
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, rounds, "in-process", wall, loop, results)
    # no messages, nothing to tell apart or refuse: no run id, no domain (and two runs of
    # one world and seed give the same summary.json but for wall_s)
    summary["run_id"], summary["domain"] = None, None
    add_health(summary)
    write_outputs(out, summary, world, loop, results)
    return summary


def start_live(live):
    """The run's Foxglove server, or LaunchError (exit 2) when it cannot listen."""
    from .live import LiveServer

    try:
        server = LiveServer(live.port, live.host)
    except Exception as exc:  # the SDK raises its own error type for a taken port
        raise LaunchError(f"the live view cannot listen on {live.host}:{live.port}: {exc}")
    print(f"live view: {server.url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
    return server


def start_live_in_process(world, live):
    """Server and ``on_round`` callback of an in-process run's live view."""
    from .live import InProcessLive, Pacer

    server = start_live(live)
    view = InProcessLive(world, server)
    if live.wait > 0:
        print(f"live view: waiting up to {live.wait:g} s for a client", flush=True)
        if not server.wait_subscribed([c.id() for c in view.channels()], live.wait):
            print("live view: no client subscribed to every channel; running", flush=True)
    pace = Pacer(live.rate)

    def on_round(r, loop, cores):
        view.publish(loop, cores)
        pace()

    return server, on_round


def live_options(args):
    from .live import LiveOptions

    if getattr(args, "live", None) is None:
        return None
    return LiveOptions(args.live, args.live_host, args.live_wait, args.live_rate)


def run_dds_cmd(world, args, out: pathlib.Path, overrides: dict) -> dict:
    """A DDS run in its own ROS domain (``--domain`` or the lowest free one), held
    reserved until its processes have stopped. The caller's ROS_DOMAIN_ID is not used:
    it is often set once for all of a shell's ROS work, which is how two runs crossed."""
    from .ros.launcher import reserved_domain, run_dds

    with reserved_domain(args.domain) as domain:
        note = (
            "chosen with --domain"
            if domain.how == "chosen"
            else "free on this machine, reserved for this run; --domain N to choose"
        )
        print(f"ROS domain {domain.id} ({note})", flush=True)
        if domain.warning:
            print(f"maslam: warning: {domain.warning}", file=sys.stderr)
        env_domain = os.environ.get("ROS_DOMAIN_ID", "")
        if env_domain and env_domain != str(domain.id):
            print(
                f"maslam: note: ROS_DOMAIN_ID={env_domain} in the environment is not used "
                f"(--domain {env_domain} runs there)",
                file=sys.stderr,
            )
        return run_dds(
            world,
            args.seed,
            args.rounds,
            out,
            overrides,
            coverage_stop=args.coverage_stop,
            record=not args.no_record,
            domain=domain.id,
            live=live_options(args),
        )


def cmd_run(args):
    from .outputs import exit_status, format_table

    from .ros import hosts
    from .world_settings import FILE_NAME as WORLD_FILE

    if hosts.wants_role(args):  # robots on separate hosts: this host's part only
        if args.settings:  # each host reads the world file itself
            print(
                "maslam: error: --set is for runs on one host; with --role or --params-only "
                "give every host a copy of the world file with the change",
                file=sys.stderr,
            )
            return 2
        return hosts.cmd_role(args)
    if args.oracle_ids and not args.in_process:  # the testbed node reads the file itself
        print("maslam: error: --oracle-ids needs --in-process", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    world = load(args.world, args.oracle_ids, args.settings, out)
    overrides = fusion_overrides(args)
    if args.gather_strategy:
        overrides["gather_strategy"] = args.gather_strategy
    if args.gather_release:
        overrides["gather_release"] = True
    names = [
        "summary.json",
        "map.png",
        "coverage.png",
        "run.mcap",
        "run.gif",
        "report.html",
        "gather.png",
    ]
    for n in names:  # a reused folder must not show an earlier run's files as this one's
        (out / n).unlink(missing_ok=True)
    forget_stale_world_file(out, args)
    names.append(WORLD_FILE)
    if args.in_process and args.executor != "default":
        print(
            "maslam: note: --executor applies to DDS runs; in-process has no executor",
            file=sys.stderr,
        )
    if args.in_process:
        summary = run_in_process_cmd(
            world,
            args.seed,
            args.rounds,
            out,
            overrides,
            coverage_stop=args.coverage_stop,
            live=live_options(args),
        )
    else:
        if args.executor != "default":
            overrides["executor"] = args.executor
        summary = run_dds_cmd(world, args, out, overrides)
    print(format_table(summary))
    if summary.get("gather") and world.tasks:
        for t in summary["gather"]:
            print(
                f"task {t['id']}: "
                + (
                    f"refused: {t['refused']}"
                    if "refused" in t
                    else f"posted round {t['posted']}, known {t['known']}, done {t['done']}"
                )
            )
    elif summary["rounds"] < summary.get("rounds_requested", summary["rounds"]):
        print(
            f"stopped after {summary['rounds']} rounds: the robots have seen "
            f"{100 * summary['world_coverage']:.1f} % of the free area"
        )
    elif "world_coverage" in summary:
        print(f"the robots have seen {100 * summary['world_coverage']:.1f} % of the free area")
    written = [str(out / n) for n in names if (out / n).exists()]
    print("wrote " + ", ".join(written))
    if (out / "report.html").exists():
        print(f"report: {(out / 'report.html').resolve()} (open it in a browser)")
    return exit_status(summary)


def cmd_montecarlo(args):
    from .montecarlo import read_reference, run_montecarlo
    from .world_settings import normalised

    reference = None
    if args.reference is not None:  # read first: a bad file costs no runs
        try:
            reference = (args.reference, read_reference(args.reference))
        except ValueError as exc:
            print(f"maslam montecarlo: {exc}", file=sys.stderr)
            return 2
    world = load(args.world, args.oracle_ids, args.settings, pathlib.Path(args.out))
    forget_stale_world_file(pathlib.Path(args.out), args)
    overrides = fusion_overrides(args)
    if getattr(args, "first_estimates", False):
        overrides["first_estimates"] = True
    result = run_montecarlo(
        world,
        args.runs,
        args.rounds,
        args.seed,
        pathlib.Path(args.out),
        overrides,
        jobs=args.jobs,
        reference=reference,
        world_set=normalised(args.settings),
    )
    print(result["text"])
    return 0


def cmd_pool(args):
    from .mc_pool import pool_montecarlo
    from .montecarlo import read_reference

    try:
        reference = (
            None if args.reference is None else (args.reference, read_reference(args.reference))
        )
        result = pool_montecarlo(args.results, pathlib.Path(args.out), reference=reference)
    except ValueError as exc:
        print(f"maslam pool: {exc}", file=sys.stderr)
        return 2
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
    if args.section in ("association", "all"):
        from maslam_robot.association_bench import (
            format_association_table,
            run_association_bench,
        )

        result["association"] = run_association_bench(repeats=5 if args.quick else 15)
        text.append(format_association_table(result["association"]))
    if args.section in ("coverage", "all"):
        from .coverage_bench import format_coverage_table, run_coverage_bench

        world = load(TOP / "config" / "worlds" / "courtyard.yaml")
        result["coverage"] = run_coverage_bench(world, seeds=(0,) if args.quick else (0, 1, 2))
        text.append(format_coverage_table(result["coverage"]))
    if args.section in ("scale", "all"):
        from .scale_bench import SCALE_WORLDS, format_scale_table, plot_scale, run_scale_bench

        worlds = [load(TOP / "config" / "worlds" / f"{name}.yaml") for name in SCALE_WORLDS]
        rounds = args.rounds or (15 if args.quick else 40)

        def done(row):
            t = row["turn_ms"]
            print(
                f"  {row['robots']} robots, {row['variant']}: median turn {t['median']:.1f} ms",
                flush=True,
            )

        print(f"scale: {', '.join(SCALE_WORLDS)}, {rounds} rounds each", flush=True)
        result["scale"] = run_scale_bench(
            worlds,
            rounds=rounds,
            progress=done,
            relay_interval=args.relay_interval,
            interleave=not args.sequential,
        )
        text.append(format_scale_table(result["scale"]))
        plot_scale(result["scale"], out / "scale.png")
        text.append(f"plotted: {out / 'scale.png'} (bytes, turn and memory against robots)")
    if args.section == "dds":  # not in "all": whole runs of 21 processes (see README)
        from .dds_bench import DDS_OVERRIDES, format_dds_table, run_dds_bench
        from .ros.launcher import reserved_domain

        world = load(TOP / "config" / "worlds" / "scale20.yaml")
        rounds = args.rounds or (5 if args.quick else 20)
        pairs = args.pairs or (1 if args.quick else 3)

        def pair_done(row):
            times = ", ".join(f"{e} {t:.1f} s" for e, t in row["dds_s"].items())
            local = f"{row['in_process_before_s']:.1f} s and {row['in_process_after_s']:.1f} s"
            print(f"  pair {row['pair']}: in-process {local} around DDS {times}")

        overrides: dict = dict(DDS_OVERRIDES)
        if args.relay_hops:
            overrides["relay_hops"] = args.relay_hops
        if args.concurrent:
            overrides["concurrent_exchange"] = True
        with reserved_domain(args.domain) as domain:
            print(
                f"dds: {world.name}, {rounds} rounds, {pairs} pairs, ROS domain {domain.id}"
                + (f", relay_hops {args.relay_hops}" if args.relay_hops else "")
                + (", concurrent_exchange" if args.concurrent else "")
            )
            result["dds"] = run_dds_bench(
                world, out / "dds", domain.id, rounds, pairs, overrides=overrides,
                progress=pair_done,
            )  # fmt: skip
        text.append(format_dds_table(result["dds"]))
    if args.section == "gather":  # not in "all": 180 whole runs (see README)
        from .gather_bench import format_gather_table, plot_gather, run_gather_bench

        seeds = range(3 if args.quick else 20)

        def row_done(row):
            print(f"  {row['case']} {row['strategy']}: done {row['done']}", flush=True)

        result["gather"] = run_gather_bench(
            lambda name: load(TOP / "config" / "worlds" / f"{name}.yaml"), seeds, progress=row_done
        )
        plot_gather(result["gather"], out / "gather.png")
        text.append(format_gather_table(result["gather"]))
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    print("\n\n".join(text))
    print(f"wrote {out / 'bench.json'}")
    return 0


def cmd_post_task(args):
    """A gathering task to a robot of a running DDS run, signed with the run's key
    (:mod:`maslam_testbed.ros.post`): 0 accepted, 1 refused (the reason), 2 otherwise."""
    from .ros.post import post_task

    code, message = post_task(
        pathlib.Path(args.out),
        args.domain,
        args.robot,
        args.task_id,
        args.waypoint,
        args.robots_needed,
        args.radius,
        args.timeout,
    )
    print(
        message if code == 0 else f"maslam: {message}",
        file=sys.stdout if code == 0 else sys.stderr,
    )
    return code


def cmd_world(args):
    """A seeded world of constant density (:mod:`maslam_testbed.worldgen`), checked by the
    loader before it is printed or written."""
    import yaml

    from .world import world_from_dict
    from .world_settings import apply
    from .worldgen import WorldSpec, generate_world, world_yaml

    width, height = args.size
    try:
        spec = WorldSpec(args.robots, width, height, seed=args.seed, name=args.name)
    except ValueError as exc:
        print(f"maslam: error: {exc}", file=sys.stderr)
        return 2
    data = apply(generate_world(spec), args.settings)
    size = f"{width:g}x{height:g}"
    settings = "".join(f" --set {s}" for s in args.settings)
    header = (
        f"Generated: ./maslam world --robots {args.robots} --size {size} --seed {args.seed}"
        f"{settings}\n"
        f"{len(data['landmarks'])} landmarks (one per {spec.spacing:g} m cell, jittered, "
        f"{100 * spec.segment_fraction:.0f} % walls), {args.robots} exploring robots along "
        "the bottom edge."
    )
    text = world_yaml(data, header)
    world = world_from_dict(yaml.safe_load(text), args.out or "<stdout>")
    if not args.out:
        sys.stdout.write(text)
        return 0
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(
        f"wrote {out}: {len(world.robots)} robots, {len(world.landmarks)} landmarks, "
        f"{size} m, seed {args.seed}"
    )
    return 0


def _size(text):
    from .worldgen import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc))


def cmd_demo(args):
    # Three robots explore the courtyard together, one process each, over DDS. Every flag
    # of `run` at its default, then the demo's own: a flag added to `run` can never be
    # missing here (twice a new one broke the demo with an AttributeError).
    world = str(TOP / "config" / "worlds" / "courtyard.yaml")
    run_args = build_parser().parse_args(["run", "--world", world, "--coverage-stop", "0.95"])
    for name, value in vars(args).items():
        if name not in ("command", "func"):
            setattr(run_args, name, value)
    print(f"MASLAM demo: {world}, {args.rounds} rounds, one process per robot over DDS")
    return cmd_run(run_args)


# The suite's files spread over every core (pytest-xdist), each file on one worker so its
# module fixtures (a run shared by its tests) are made once; most of a DDS test's time is
# waiting on other processes, so two workers overlap well on two cores. ``-n 0`` after
# ``./maslam test`` runs it in one process (the later option wins).
PARALLEL_TESTS = ["-n", "auto", "--dist", "loadfile"]


def cmd_test(args):
    """The suite, or (``./maslam test tests/test_x.py`` or a ``file::test`` node) only the
    test files and nodes named: pytest runs every path it is given, so the suite's folder
    is given only when none is named."""
    named = [a for a in args.pytest_args if not a.startswith("-") and _names_tests(a)]
    cmd = [sys.executable, "-m", "pytest", *([] if named else [str(TOP / "tests")]), "-q"]
    cmd += [*PARALLEL_TESTS, *args.pytest_args]
    return subprocess.call(cmd, cwd=TOP)


def _names_tests(arg: str) -> bool:
    """Is this pytest argument a test file, folder or node (``path::name``)?"""
    path = arg.split("::", 1)[0]
    return path.endswith(".py") or "::" in arg or (TOP / path).is_dir()


def build_parser():
    p = CommandLineParser(
        prog="maslam", description="MASLAM: multi-robot EKF-SLAM on ROS 2 Jazzy."
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=CommandLineParser)
    sub.required = True

    def settings_flag(sp, text):  # --set KEY=VALUE (world_settings.py)
        sp.add_argument(
            "--set", action="append", default=[], dest="settings", metavar="KEY=VALUE", help=text
        )

    def fusion_flags(sp):
        sp.add_argument(
            "--fusion",
            choices=["exact", "naive"],
            default="exact",
            help="map fusion policy (default exact: consistent; naive: the paper's)",
        )
        sp.add_argument("--no-share", action="store_true", help="robots exchange nothing")
        sp.add_argument(
            "--oracle-ids",
            action="store_true",
            help="a world with hidden ids run with the oracle's instead (same misses and "
            "bias, no clutter): the reference of its association",
        )
        settings_flag(
            sp,
            "change a key of the world file for this run, repeatable: dotted inside a "
            "mapping (faults.clutter=1), an item of a list by its id (robots.2.sensor."
            "range=4), the value read as YAML (relay_hops=2, compass=false); the changed "
            "world is checked, and written to <out>/world.yaml",
        )

    def domain_flag(sp):
        sp.add_argument(
            "--domain",
            type=_domain,
            default=None,
            help="DDS mode: run in this ROS domain (default: the lowest free one of 1-100, "
            "reserved for the run; ROS_DOMAIN_ID is not used)",
        )

    def live_flags(sp):
        sp.add_argument(
            "--live",
            type=_port,
            nargs="?",
            const=8765,
            default=None,
            metavar="PORT",
            help="serve the run live over the Foxglove WebSocket protocol (default port "
            "8765; 0: any free port)",
        )
        sp.add_argument(
            "--live-host",
            default="127.0.0.1",
            help="address the live view listens on (default 127.0.0.1: this machine only)",
        )
        sp.add_argument(
            "--live-wait",
            type=_nonneg_float,
            default=0.0,
            metavar="S",
            help="wait up to S s before the first round for a client subscribed to every "
            "channel (default 0: do not wait)",
        )
        sp.add_argument(
            "--live-rate",
            type=_nonneg_float,
            default=10.0,
            metavar="HZ",
            help="in-process with --live: at most HZ rounds per second (default 10; 0: "
            "as fast as it runs)",
        )

    r = sub.add_parser("run", help="run a world and write summary.json and map.png")
    r.add_argument("--world", required=True, help="world YAML file")
    r.add_argument("--seed", type=_nonneg_int, default=0)
    r.add_argument("--rounds", type=_positive_int, default=100)
    r.add_argument("--out", default="runs/latest")
    r.add_argument("--in-process", action="store_true", help="run without ROS, same numbers")
    r.add_argument(
        "--gather-strategy",
        choices=["recruit_first", "go_straight", "managed"],
        help="how robots gather for a posted task (world file tasks; default go_straight)",
    )
    r.add_argument(
        "--gather-release",
        action="store_true",
        help="robots leave a task once their state shows it done, and explore again",
    )
    r.add_argument(
        "--no-record", action="store_true", help="DDS mode: do not record run.mcap / run.gif"
    )
    r.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="default",
        help="DDS mode: the executor every node spins in (parameter executor): default "
        "(rclpy's Python executors) or events (rclpy's EventsExecutor: the same run, "
        "faster messages; README 'The executors')",
    )
    domain_flag(r)
    from .ros.hosts import add_flags as multihost_flags

    multihost_flags(r)
    live_flags(r)
    r.add_argument(
        "--coverage-stop",
        type=_fraction,
        default=0.95,
        help="worlds with exploring robots: stop when the robots have truly seen "
        "this fraction of the free area (default 0.95; 1 = never)",
    )
    fusion_flags(r)
    r.set_defaults(func=cmd_run)

    m = sub.add_parser("montecarlo", help="seeded runs in-process; NEES/NIS consistency")
    m.add_argument("--world", required=True)
    m.add_argument("--runs", type=_positive_int, default=50)
    m.add_argument("--rounds", type=_positive_int, default=500)
    m.add_argument("--seed", type=_nonneg_int, default=0)
    m.add_argument("--out", default="runs/montecarlo")
    m.add_argument(
        "--jobs",
        type=_positive_int,
        default=1,
        help="runs at once in forked workers (default 1); the result does not depend on it",
    )
    fusion_flags(m)
    m.add_argument(
        "--first-estimates",
        action="store_true",
        help="first-estimates Jacobians in every robot's filter (nonlinear sensor models)",
    )
    m.add_argument(
        "--reference",
        metavar="DIR",
        help="an earlier Monte Carlo's output (its consistency.json): print each robot's "
        "mean landmark RMSE as a ratio to that one's, with its standard error",
    )
    m.set_defaults(func=cmd_montecarlo)

    pl = sub.add_parser(
        "pool",
        help="pool Monte Carlo results of disjoint seed sets into the result of all their runs",
    )
    pl.add_argument("results", nargs="+", metavar="DIR", help="montecarlo --out directories")
    pl.add_argument("--out", default="runs/montecarlo_pooled")
    pl.add_argument(
        "--reference",
        metavar="DIR",
        help="as montecarlo's: each robot's mean landmark RMSE as a ratio to that one's",
    )
    pl.set_defaults(func=cmd_pool)

    b = sub.add_parser("bench", help="filter speed vs dense references; exploration speed-up")
    b.add_argument("--quick", action="store_true", help="fewer sizes and seeds")
    b.add_argument(
        "--section",
        choices=["filter", "association", "coverage", "scale", "gather", "dds", "all"],
        default="all",
        help="filter: EKF speed and memory; association: JCBB time per turn vs the "
        "update; coverage: collaborative exploration; "
        "scale: turn time, bytes and memory for 5, 10 and 20 robots; gather: the "
        "gathering strategies over 20 seeds (not in all); dds: scale20 lean over DDS "
        "(both executors) against in-process, time per round (not in all)",
    )
    b.add_argument(
        "--rounds", type=_positive_int, default=0, help="scale: rounds per world (default 40)"
    )
    b.add_argument(
        "--pairs", type=_positive_int, default=0, help="dds: alternating pairs (default 3)"
    )
    b.add_argument(
        "--relay-interval",
        type=_nonneg_int,
        default=0,
        help="scale: the lean robots' relay_interval (rounds before a relayed map is "
        "resent; default 0: resend_interval, as shipped)",
    )
    b.add_argument(
        "--relay-hops",
        type=_nonneg_int,
        default=0,
        help="dds: the robots' relay_hops (their horizon in hops; default 0: none, as "
        "shipped; the scale section runs lean-h2 beside lean itself)",
    )
    b.add_argument(
        "--concurrent",
        action="store_true",
        help="dds: the robots ask all their neighbours at once (concurrent_exchange, as "
        "multi-host runs do; default: one after another, the paper's)",
    )
    b.add_argument(
        "--sequential",
        action="store_true",
        help="scale: run each world alone, one after another (default: all worlds "
        "interleaved round by round, so the machine's speed changes hit them alike)",
    )
    domain_flag(b)
    b.add_argument("--out", default="runs/bench")
    b.set_defaults(func=cmd_bench)

    w = sub.add_parser("world", help="generate a seeded world of constant landmark density")
    w.add_argument("--robots", type=_positive_int, required=True, help="exploring robots")
    w.add_argument("--size", type=_size, required=True, help="WxH in metres, e.g. 120x80")
    w.add_argument("--seed", type=_nonneg_int, default=0)
    w.add_argument("--name", default="", help="world name (default scale<robots>)")
    w.add_argument("--out", default="", help="world YAML file to write (default: stdout)")
    settings_flag(
        w,
        "a key of the generated world changed or added, repeatable (as run's --set: "
        "sharing=lean, relay_hops=2, robots.3.faults.bias=[0.5,0.0])",
    )
    w.set_defaults(func=cmd_world)

    pt = sub.add_parser(
        "post-task", help="post a gathering task to a robot of a running DDS run (signed)"
    )
    pt.add_argument("--out", required=True, help="the run's --out folder (its params/)")
    pt.add_argument("--domain", type=_domain, required=True, help="the run's ROS domain")
    pt.add_argument("--robot", type=_positive_int, required=True, help="robot to post to")
    pt.add_argument("--task-id", type=int, required=True, help="> 0, unique in the run")
    pt.add_argument(
        "--waypoint",
        type=float,
        nargs=2,
        required=True,
        metavar=("X", "Y"),
        help="m, in that robot's own frame",
    )
    pt.add_argument("--robots-needed", type=int, required=True)
    pt.add_argument("--radius", type=float, required=True, help="m")
    pt.add_argument("--timeout", type=_nonneg_float, default=30.0, help="s to wait (30)")
    pt.set_defaults(func=cmd_post_task)

    d = sub.add_parser("demo", help="the showcase: the multi-robot world over DDS")
    d.add_argument("--rounds", type=_positive_int, default=150)
    d.add_argument("--seed", type=_nonneg_int, default=0)
    d.add_argument("--out", default="runs/latest")
    domain_flag(d)
    live_flags(d)
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("test", help="run the test suite (pytest)")
    t.add_argument("pytest_args", nargs=argparse.REMAINDER)
    t.set_defaults(func=cmd_test)
    return p


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    from .world import WorldError
    from .world_settings import SettingError

    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["test"] and len(argv) > 1 and argv[1] not in ("-h", "--help"):
        # everything after `test` is pytest's (argparse's REMAINDER stops at a leading option)
        return cmd_test(argparse.Namespace(pytest_args=argv[1:]))
    args = parser.parse_args(argv)
    # SIGTERM ends a command as Ctrl-C does: the run's processes are stopped, not orphaned
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        return args.func(args)
    except (WorldError, SettingError, LaunchError) as exc:
        print(f"maslam: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
