"""Robots on separate hosts: one ``./maslam run --role ...`` per host, all from one world
file and one set of parameter files.

A multi-host run is the testbed on one host and each robot on its own (or any mix):
``--role testbed`` starts the testbed here, ``--role robot:<id>`` robot ``<id>``,
``--params-only`` writes the parameter files and starts nothing. Every host must use the
same ``--domain`` and ``--discovery`` and the same run id and key: the first host to
write ``<out>/params/`` makes them, a host that finds them there (copied with
``scp -rp``, the key stays 0600) reuses them, so the files of one run are the same
everywhere.

The parameter files name no path of the machine that wrote them: the world file is
copied into ``<out>/params/``, and every path in them (``world_file``, ``key_file``,
``out_dir``) is relative to ``<out>``, the working directory of the processes.

Discovery (:func:`discovery_env`): ``localhost`` (the default of every other run, DDS
stays on this machine), ``subnet`` (multicast discovery on the local subnet) or
``static`` (multicast kept on this machine, unicast to the hosts of ``ROS_STATIC_PEERS``
/ ``--peers``). Off this
machine the processes use the project's Fast DDS profile,
``config/dds/fastdds_multihost.xml`` (small datagrams, fast heartbeat), and the run's
timeouts are derived from it and from the link budget (:mod:`maslam_robot.dds_timing`):
``turn_timeout``, ``report_timeout``, ``handshake_timeout`` for the testbed,
``exchange_timeout`` for the robots, which also ask their neighbours concurrently
(``concurrent_exchange``).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from typing import Optional

import yaml

from maslam_robot import auth, dds_timing

from .launcher import TOP, LaunchError, child_env, executable, params_yaml

DISCOVERY = ("localhost", "subnet", "static")
PROFILE = TOP / "config" / "dds" / "fastdds_multihost.xml"
# The worst path a message of a multi-host run is budgeted for: robot to robot, two
# robot links of 20 ms and 20 % loss each way (the harder target).
DEFAULT_LINK = dds_timing.LinkBudget(rtt=0.08, loss=1.0 - 0.8**2, epsilon=1e-6)


@dataclass(frozen=True)
class Role:
    kind: str  # "testbed" or "robot"
    robot_id: Optional[int] = None

    def __str__(self) -> str:
        return "testbed" if self.kind == "testbed" else f"robot:{self.robot_id}"


def parse_role(text: str) -> Role:
    """``testbed`` or ``robot:<id>``; ValueError otherwise."""
    if text == "testbed":
        return Role("testbed")
    kind, _, rid = text.partition(":")
    if kind == "robot" and rid.isdigit() and int(rid) > 0:
        return Role("robot", int(rid))
    raise ValueError(f"expected testbed or robot:<id>, got {text!r}")


def discovery_env(env: dict, discovery: str, peers: str = "") -> dict:
    """``env`` with the discovery of a run: LOCALHOST as every run has it, or off this
    machine (SUBNET, or static peers alone) with the project's Fast DDS profile."""
    env = dict(env)
    if discovery not in DISCOVERY:
        raise LaunchError(f"discovery must be one of {', '.join(DISCOVERY)}, got {discovery!r}")
    if discovery == "localhost":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        return env
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)  # the profile's transport, nothing else
    if discovery == "subnet":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    else:
        peers = peers or env.get("ROS_STATIC_PEERS", "")
        if not peers:
            raise LaunchError("--discovery static needs --peers HOST;HOST or ROS_STATIC_PEERS")
        # LOCALHOST, not OFF: with OFF rmw ignores the static peers too (tried: the
        # testbed found no robot); LOCALHOST keeps multicast on this machine.
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_STATIC_PEERS"] = peers.replace(",", ";")
    return env


def derived_timeouts(world, rounds: int, link=DEFAULT_LINK) -> dds_timing.RunTimeouts:
    """The run's timeouts from the world's sizes and the profile's settings."""
    settings = dds_timing.settings_from_profile(PROFILE)
    sighting = 10
    return dds_timing.run_timeouts(
        len(world.landmarks), len(world.robots), int(rounds), sighting, settings, link
    )


def multihost_overrides(timeouts: dds_timing.RunTimeouts) -> dict:
    """What a multi-host run sets in every robot's parameters (and, for the same
    results, in an in-process reference run)."""
    return {"concurrent_exchange": True, "exchange_timeout": float(timeouts.exchange)}


def _run_identity(pdir: pathlib.Path) -> tuple[str, bool]:
    """The run id (and whether it was found): reused from ``run.yaml`` with its
    ``run.key`` when both are there, else both made anew."""
    run_file, key_file = pdir / "run.yaml", pdir / "run.key"
    if run_file.exists() and key_file.exists():
        auth.read_key_file(str(key_file))  # refuses a key others can read
        data = yaml.safe_load(run_file.read_text()) or {}
        if isinstance(data, dict) and isinstance(data.get("run_id"), str) and data["run_id"]:
            return data["run_id"], True
    run_id = auth.new_run_id()
    auth.write_key_file(key_file, auth.new_key())
    auth.write_private(run_file, yaml.safe_dump({"run_id": run_id}))
    return run_id, False


def write_host_params(
    out: pathlib.Path,
    world,
    seed: int,
    rounds: int,
    overrides: dict,
    coverage_stop: float = 1.0,
    timeouts: Optional[dds_timing.RunTimeouts] = None,
    progress: bool = True,
) -> tuple[pathlib.Path, bool]:
    """The parameter files of a multi-host run in ``out/params`` (0700, files 0600):
    ``run.yaml`` and ``run.key`` (reused when there), a copy of the world file,
    ``testbed.yaml`` and ``robot<id>.yaml`` per robot, every path relative to ``out``.
    Returns the folder and whether the run's id and key were reused."""
    from ..runner import robot_parameters

    pdir = out / "params"
    pdir.mkdir(parents=True, exist_ok=True, mode=0o700)
    pdir.chmod(0o700)
    run_id, reused = _run_identity(pdir)
    timeouts = timeouts or derived_timeouts(world, rounds)
    world_copy = pdir / pathlib.Path(world.path).name
    if pathlib.Path(world.path).resolve() != world_copy.resolve():
        shutil.copyfile(world.path, world_copy)
        world_copy.chmod(0o600)
    run = {"run_id": run_id, "key_file": "params/run.key"}
    robot_overrides = {**run, **multihost_overrides(timeouts), **(overrides or {})}
    for spec in world.robots:
        others = ",".join(str(r) for r in world.robot_ids if r != spec.id)
        params = robot_parameters(world, spec, {**robot_overrides, "peers": others})
        params["handshake_timeout"] = float(timeouts.peer_handshake)
        # the robot's host ends with the run, once a lost report could no longer be repaired
        params["exit_after_report"] = float(timeouts.report)
        text = params_yaml({f"/robot{spec.id}/slam_robot": {"ros__parameters": params}}, False)
        auth.write_private(pdir / f"robot{spec.id}.yaml", text)
    testbed = {
        "world_file": f"params/{world_copy.name}",
        "seed": int(seed),
        "rounds": int(rounds),
        "out_dir": ".",
        "progress": bool(progress),
        "coverage_stop": float(coverage_stop),
        "turn_timeout": float(timeouts.turn),
        "report_timeout": float(timeouts.report),
        "handshake_timeout": float(timeouts.handshake),
        **run,
    }
    text = params_yaml({"/testbed": {"ros__parameters": testbed}})
    auth.write_private(pdir / "testbed.yaml", text)
    return pdir, reused


def role_command(role: Role, world) -> list:
    """The command line of a role's process, run with ``<out>`` as working directory."""
    if role.kind == "testbed":
        return [
            executable("maslam_testbed", "testbed"),
            "--ros-args",
            "--params-file",
            "params/testbed.yaml",
        ]
    if role.robot_id not in world.robot_ids:
        raise LaunchError(f"robot {role.robot_id} is not in {world.path}")
    cmd = [executable("maslam_robot", "slam_robot"), "--ros-args", "-r"]
    cmd.append(f"__ns:=/robot{role.robot_id}")
    defaults = TOP / "config" / "robot.yaml"
    if defaults.exists():
        cmd += ["--params-file", str(defaults)]
    return cmd + ["--params-file", f"params/robot{role.robot_id}.yaml"]


def run_role(
    role: Role, world, out: pathlib.Path, domain: int, discovery: str, peers: str = ""
) -> int:
    """Start ``role``'s process here, in ``out``, and wait for it (a robot: until the
    report timeout after it answered the testbed's end-of-run report, or until it is
    stopped, SIGINT or SIGTERM); its exit status."""
    env = discovery_env(child_env(domain), discovery, peers)
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    log_path = logs / f"{'testbed' if role.kind == 'testbed' else f'robot{role.robot_id}'}.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            role_command(role, world),
            cwd=out,
            env=env,
            stdout=log,
            stderr=None if role.kind == "testbed" else subprocess.STDOUT,
        )

    def stop(signum, frame):
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        while True:
            try:
                return proc.wait()
            except KeyboardInterrupt:
                stop(signal.SIGINT, None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def host_instructions(out: pathlib.Path, world, domain, discovery: str) -> str:
    d = f"--domain {domain}" if domain is not None else "--domain N"
    common = f"--world {world.path} --out {out} {d} --discovery {discovery}"
    lines = [f"wrote {out / 'params'}: copy it to every host (scp -rp keeps the key 0600)"]
    for rid in world.robot_ids:
        lines.append(f"  robot host {rid}: ./maslam run {common} --role robot:{rid}")
    lines.append(f"  testbed host:  ./maslam run {common} --role testbed   (last)")
    return "\n".join(lines)


def cmd_role(args) -> int:
    """``./maslam run --role ... | --params-only``: the multi-host part of ``run``."""
    from ..outputs import exit_status, format_table
    from ..world import load_world

    world = load_world(args.world)
    out = pathlib.Path(args.out)
    if args.in_process:
        raise LaunchError("--role and --params-only are for DDS runs, not --in-process")
    try:
        role = parse_role(args.role) if args.role else None
    except ValueError as exc:
        raise LaunchError(f"--role: {exc}")
    if role is not None and args.domain is None:
        raise LaunchError("a multi-host run needs --domain N, the same on every host")
    fusion = "none" if args.no_share else args.fusion
    pdir, reused = write_host_params(
        out, world, args.seed, args.rounds, {"fusion": fusion}, args.coverage_stop
    )
    if reused:
        print(f"run id and key of {pdir} reused (the files of one run on every host)")
    if args.params_only or role is None:
        print(host_instructions(out, world, args.domain, args.discovery))
        return 0
    print(f"{role} in ROS domain {args.domain}, discovery {args.discovery}", flush=True)
    if role.kind == "testbed":
        (out / "summary.json").unlink(missing_ok=True)
    code = run_role(role, world, out, args.domain, args.discovery, args.peers)
    if role.kind == "robot":
        return 0 if code in (0, -signal.SIGINT, 130) else 2
    if code != 0 or not (out / "summary.json").exists():
        print(f"maslam: testbed exited with status {code}; see {out}/logs", file=sys.stderr)
        return 2
    import json

    summary = json.loads((out / "summary.json").read_text())
    print(format_table(summary))
    return exit_status(summary)


def add_flags(parser) -> None:
    """``run``'s multi-host flags (README "Robots on separate hosts")."""
    parser.add_argument(
        "--role",
        default=None,
        help="multi-host: start only this host's process, testbed or robot:<id> "
        "(needs --domain; every host uses the same world, --out files, --domain)",
    )
    parser.add_argument(
        "--params-only",
        action="store_true",
        help="multi-host: only write <out>/params (a new run id and key unless there) "
        "and print each host's command",
    )
    parser.add_argument(
        "--discovery",
        choices=DISCOVERY,
        default="localhost",
        help="DDS discovery: localhost (default: this machine only), subnet (multicast "
        "on the local subnet) or static (only --peers / ROS_STATIC_PEERS); off this "
        "machine with config/dds/fastdds_multihost.xml",
    )
    parser.add_argument(
        "--peers",
        default=os.environ.get("ROS_STATIC_PEERS", ""),
        help="--discovery static: the other hosts, HOST;HOST (default ROS_STATIC_PEERS)",
    )


def wants_role(args) -> bool:
    """Whether ``run``'s arguments ask for a multi-host part (``demo`` has none)."""
    return bool(
        getattr(args, "role", None)
        or getattr(args, "params_only", False)
        or getattr(args, "discovery", "localhost") != "localhost"
    )
