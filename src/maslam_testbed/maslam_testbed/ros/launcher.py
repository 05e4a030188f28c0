"""Starting and stopping the processes of a DDS run: robots, testbed and recorder.

A run over DDS is one process for the testbed, one per robot (``ros2 run``'s
executables, resolved through the ament index as ``ros2 run`` does) and optionally the
recorder, all fed from parameter files written from the world file
(:func:`write_params`). :func:`run_dds` runs one to the end; :func:`start_dds` starts
one for fault tests. Every process is stopped by one loop, :func:`stop_processes`
(SIGINT, then SIGKILL after a timeout). This module starts processes; it does not
import rclpy itself.

Runs that cannot cross: each run gets a run id and a key (:mod:`maslam_robot.auth`),
written with the parameter files readable by the owner only, and ``./maslam run`` runs
it in a ROS domain of its own (:func:`reserved_domain`): DDS never delivers one domain's
messages to another, and a message that crosses anyway (two runs forced onto one
``--domain``) is refused by its run id and mac.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Optional

import yaml

from maslam_robot import auth

from ..recording import RECORDER_NODE

TOP = pathlib.Path(os.environ.get("MASLAM_TOP", pathlib.Path.cwd()))


class LaunchError(RuntimeError):
    """A process of the run could not be found, started or finished normally."""


# ------------------------------------------------------------------ ROS domains
# domain_coordinator's lock ports (32768 + id, ids 1-100): the tests reserve their
# domains with it, so a run and a test never pick the same one.
DOMAIN_LOCK_PORT_BASE = 32768
AUTO_DOMAINS = range(1, 101)
MAX_DOMAIN = 232  # Fast DDS: the highest id whose RTPS ports (7400 + 250 id + ...) fit
# RTPS well-known ports (DDSI-RTPS 9.6.1.1): participant p of domain d listens for
# discovery on 7400 + 250 d + 10 + 2 p, also with discovery kept to this machine.
RTPS_PORT_BASE, RTPS_DOMAIN_GAIN, RTPS_UNICAST_OFFSET, RTPS_PARTICIPANT_GAIN = 7400, 250, 10, 2
PARTICIPANTS_CHECKED = 16


def _udp_port_taken(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("", port))
    except OSError:
        return True
    finally:
        s.close()
    return False


def domain_has_participants(domain: int) -> bool:
    """True when a DDS participant on this machine (ours or anyone's, reserved or not)
    holds one of the first discovery ports of ``domain``."""
    base = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain + RTPS_UNICAST_OFFSET
    return any(
        _udp_port_taken(base + RTPS_PARTICIPANT_GAIN * p) for p in range(PARTICIPANTS_CHECKED)
    )


def _lock_domain(domain: int) -> Optional[socket.socket]:
    """Bind ``domain``'s lock port (the reservation, held while the socket is open), or
    None when someone holds it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("", DOMAIN_LOCK_PORT_BASE + domain))
    except OSError:
        s.close()
        return None
    return s


@dataclass
class Domain:
    id: int
    how: str  # "reserved" (found free) or "chosen" (--domain)
    warning: str = ""  # why a chosen domain may be shared


@contextlib.contextmanager
def reserved_domain(chosen: Optional[int] = None) -> Iterator[Domain]:
    """The ROS domain of one run, reserved while the context lasts.

    ``chosen`` None: the lowest of ids 1-100 that nobody has reserved (domain_coordinator's
    lock ports, which the tests use too) and that has no DDS participant on this machine.
    ``chosen`` N: N (``--domain``, e.g. for a multi-host run), reserved when it can be,
    with a warning when another run or graph on this machine is already there."""
    lock = None
    if chosen is None:
        for d in AUTO_DOMAINS:
            lock = _lock_domain(d)
            if lock is None:
                continue
            if domain_has_participants(d):  # someone on it without reserving it
                lock.close()
                lock = None
                continue
            domain = Domain(d, "reserved")
            break
        else:
            raise LaunchError(
                f"no free ROS domain in {AUTO_DOMAINS.start}-{AUTO_DOMAINS.stop - 1}"
            )
    else:
        if not 0 <= chosen <= MAX_DOMAIN:
            raise LaunchError(f"ROS domain {chosen} is not in 0-{MAX_DOMAIN}")
        warning = ""
        if chosen in AUTO_DOMAINS:
            lock = _lock_domain(chosen)
            if lock is None:
                warning = f"domain {chosen} is reserved by another run or test on this machine"
        if not warning and domain_has_participants(chosen):
            warning = f"domain {chosen} already has DDS participants on this machine"
        domain = Domain(chosen, "chosen", warning)
    try:
        yield domain
    finally:
        if lock is not None:
            lock.close()


def child_env(domain: Optional[int] = None) -> dict:
    """Environment of the run's processes: discovery kept on this machine, and the run's
    domain when given (else the caller's ``ROS_DOMAIN_ID``, as the tests set it)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain))
    return env


def stop_processes(procs: dict, timeout: float = 10.0) -> dict:
    """SIGINT every live process of ``{name: Popen}``, SIGKILL what is left after
    ``timeout`` s; returns ``{name: exit status}``."""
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


def executable(package: str, name: str) -> str:
    """Resolve an executable the way ``ros2 run`` does: ament index prefix, lib/<pkg>/<exe>."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise LaunchError(f"package {package!r} not found: is install/setup.bash sourced?")
    path = pathlib.Path(prefix) / "lib" / package / name
    if not os.access(path, os.X_OK):
        raise LaunchError(f"executable {path} not found")
    return str(path)


class _Quoted(str):
    """A string value of a ROS parameter file, written quoted (:func:`params_yaml`)."""


def _represent_quoted(dumper, value):
    return dumper.represent_scalar("tag:yaml.org,2002:str", str(value), style="'")


class _ParamsDumper(yaml.SafeDumper):
    pass


_ParamsDumper.add_representer(_Quoted, _represent_quoted)


def _quote_strings(value):
    if isinstance(value, str):
        return _Quoted(value)
    if isinstance(value, dict):
        return {k: _quote_strings(v) for k, v in value.items()}  # (keys stay plain)
    if isinstance(value, (list, tuple)):
        return [_quote_strings(v) for v in value]
    return value


def params_yaml(data: dict, sort_keys: bool = True) -> str:
    """A ROS 2 parameter file (``--params-file``) of ``data``, every string value quoted.
    rcl's parser types an unquoted scalar by its look, and PyYAML leaves unquoted the
    strings that YAML 1.1 reads as strings: a run id such as ``671195538218e5`` (hex) was
    written bare and read by the nodes as the double 6.71195538218e+16 (the node then
    refused its ``run_id``, a string parameter)."""
    return yaml.dump(_quote_strings(data), Dumper=_ParamsDumper, sort_keys=sort_keys)


def start_peers(world, robot_id: int) -> str:
    """Robot ``robot_id``'s ``peers`` in a run on one host: the robots within radio range
    of its start, whom it meets in round 0 (:meth:`World.start_neighbours`).

    Its client of a peer's ``get_map`` is then made, and the reply path proven by the
    start-up handshake, before the first round. Made at first contact instead, in round
    0, the first reply waited for the middleware to match the new client's reader: the
    responder's rmw_fastrtps holds a reply until its writer has matched the asking
    client's reply reader, up to the writer's ``max_blocking_time``
    (``__rmw_send_response``; 72-86 ms measured), and round 0 of ``scale20`` took
    1.4-1.9 s against 0.5-0.9 s for the later rounds (README "First contacts over DDS").
    Not every robot: each client of a service receives every reply of it, so clients
    for all 19 others made every later round slower (a DDS run 16.3 s against
    13.1-15.5 s)."""
    return ",".join(str(r) for r in world.start_neighbours(robot_id))


def write_params(
    out: pathlib.Path,
    world,
    overrides: dict,
    seed: int,
    rounds: int,
    progress: bool = True,
    coverage_stop: float = 1.0,
    per_robot: dict | None = None,
    run_id: str | None = None,
    await_subscriber: str = "",
):
    """Parameter files of a run in ``out/params`` (mode 0700, every file 0600):
    ``robots.yaml``, ``testbed.yaml`` and ``run.key``, the run's new HMAC key, which
    both name (``key_file``) with the run id (``run_id``, new unless given).
    ``per_robot[id]`` overrides one robot's parameters; ``await_subscriber`` names a node
    (the recorder) the testbed's first round waits for."""
    from ..runner import robot_parameters

    pdir = out / "params"
    pdir.mkdir(parents=True, exist_ok=True, mode=0o700)
    pdir.chmod(0o700)  # an existing folder keeps its mode under mkdir
    key_file = pdir / "run.key"
    auth.write_key_file(key_file, auth.new_key())
    run = {"run_id": run_id or auth.new_run_id(), "key_file": str(key_file.resolve())}
    robots = {
        f"/robot{spec.id}/slam_robot": {
            "ros__parameters": robot_parameters(
                world,
                spec,
                {
                    **run,
                    "peers": start_peers(world, spec.id),
                    **(overrides or {}),
                    **(per_robot or {}).get(spec.id, {}),
                },
            )
        }
        for spec in world.robots
    }
    auth.write_private(pdir / "robots.yaml", params_yaml(robots))
    testbed = {
        "/testbed": {
            "ros__parameters": {
                "world_file": str(pathlib.Path(world.path).resolve()),
                "seed": int(seed),
                "rounds": int(rounds),
                "out_dir": str(out.resolve()),
                "progress": bool(progress),
                "coverage_stop": float(coverage_stop),
                "await_subscriber": str(await_subscriber),
                # one knob for every node of the run (``./maslam run --executor``)
                "executor": str((overrides or {}).get("executor", "default")),
                **run,
            }
        }
    }
    auth.write_private(pdir / "testbed.yaml", params_yaml(testbed))
    return pdir


def robot_command(world_spec, pdir: pathlib.Path, extra_args=()) -> list:
    """Command line of one robot process: ``ros2 run``'s executable, its namespace, the
    default parameters and the per-run file (later files override earlier ones)."""
    cmd = [
        executable("maslam_robot", "slam_robot"),
        "--ros-args",
        "-r",
        f"__ns:=/robot{world_spec.id}",
    ]
    defaults = TOP / "config" / "robot.yaml"
    if defaults.exists():
        cmd += ["--params-file", str(defaults)]
    return cmd + ["--params-file", str(pdir / "robots.yaml")] + list(extra_args)


def start_robots(
    world, pdir: pathlib.Path, logs: pathlib.Path, extra_args=(), env: dict | None = None
) -> dict:
    """One process per robot, output to ``logs/robot<id>.log``; ``{id: Popen}``."""
    robots = {}
    for spec in world.robots:
        with open(logs / f"robot{spec.id}.log", "w") as log:
            robots[spec.id] = subprocess.Popen(
                robot_command(spec, pdir, extra_args),
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env or child_env(),
            )
    return robots


class RecorderProcess:
    """The recorder as a child process, for ``run_dds``: it prints ``ready`` once
    subscribed and ``matched <topic>`` once a publisher of an expected topic is matched."""

    def __init__(self, exe: str, output, robot_ids, params_dir, log_path, env=None, live=None):
        self.log_path = log_path
        params: dict[str, Any] = {"output": str(pathlib.Path(output).resolve()) if output else ""}
        if live is not None:  # maslam_testbed.live.LiveOptions: it serves the live view
            params["live_port"], params["live_host"] = int(live.port), str(live.host)
        if robot_ids:
            params["expected_robots"] = [int(r) for r in robot_ids]
        pfile = pathlib.Path(params_dir) / "recorder.yaml"
        auth.write_private(pfile, params_yaml({"/recorder": {"ros__parameters": params}}))
        with open(log_path, "w") as log:
            self.proc = subprocess.Popen(
                [exe, "--ros-args", "--params-file", str(pfile)],
                stdout=subprocess.PIPE,
                stderr=log,
                env=env or child_env(),
            )
        self.lines: set[str] = set()
        self._buf = b""

    def wait_for(self, lines, timeout: float) -> bool:
        """Read its stdout until every one of ``lines`` was printed (True) or the timeout
        or its exit (False)."""
        assert self.proc.stdout is not None  # started with stdout=PIPE
        want = set(lines)
        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while not want <= self.lines:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(min(left, 0.2)):
                    if left <= 0 or self.proc.poll() is not None:
                        return False
                    continue
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    return False  # stdout closed: it has exited
                self._buf += chunk
                *done, self._buf = self._buf.split(b"\n")
                self.lines.update(x.decode(errors="replace").strip() for x in done)
        return True

    def live_url(self) -> str | None:
        """Where it serves the live view (its ``live <url>`` line), once ready."""
        urls = [x.split(" ", 1)[1] for x in self.lines if x.startswith("live ws")]
        return urls[0] if urls else None

    def wait_matched(self, topics, timeout: float) -> bool:
        return self.wait_for([f"matched {t}" for t in topics], timeout)

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT it and wait until it has finalised its file; its exit status."""
        code = stop_processes({"recorder": self.proc}, timeout)["recorder"]
        assert self.proc.stdout is not None  # started with stdout=PIPE
        self.proc.stdout.close()
        return code


def start_recorder(
    exe: str, output, robot_ids, params_dir, log_path, timeout: float = 30.0, env=None, live=None
) -> RecorderProcess:
    """Start the recorder and wait until it is subscribed (``ready``); RuntimeError if it
    does not get there in time. ``output`` None: no file (it serves ``live`` only)."""
    rec = RecorderProcess(exe, output, robot_ids, params_dir, log_path, env, live)
    if rec.wait_for(["ready"], timeout):
        return rec
    code = rec.stop(timeout=2.0)
    raise LaunchError(f"the recorder did not start (status {code}); see {log_path}")


def run_dds(
    world,
    seed,
    rounds,
    out: pathlib.Path,
    overrides: dict,
    progress=True,
    robot_extra_args=None,
    record: bool = True,
    coverage_stop: float = 1.0,
    domain: int | None = None,
    per_robot: dict | None = None,
    live=None,
) -> dict:
    """One process for the testbed and one per robot, over DDS, in ROS domain ``domain``
    (None: the caller's ``ROS_DOMAIN_ID``). Returns the summary.

    With ``record`` a recorder process, subscribed before the others start, writes every
    topic of the run to ``<out>/run.mcap``, animated afterwards as ``<out>/run.gif``.
    With ``live`` (:class:`maslam_testbed.live.LiveOptions`) the recorder (recording or
    not) also serves every message over the Foxglove WebSocket protocol until it stops."""
    env = child_env(domain)
    out.mkdir(parents=True, exist_ok=True)
    recording = record or live is not None
    pdir = write_params(
        out,
        world,
        overrides,
        seed,
        rounds,
        progress,
        coverage_stop,
        per_robot=per_robot,
        # the testbed's topics too: their first round waits until the recorder matches them
        await_subscriber=RECORDER_NODE if recording else "",
    )
    testbed_exe = executable("maslam_testbed", "testbed")
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    recorder, mcap_path = None, out / "run.mcap"
    if recording:
        recorder = start_recorder(
            executable("maslam_testbed", "recorder"),
            mcap_path if record else None,
            [spec.id for spec in world.robots],
            pdir,
            logs / "recorder.log",
            env=env,
            live=live,
        )
        if live is not None:
            print(
                f"live view: {recorder.live_url()} (Foxglove: Open connection, Foxglove "
                "WebSocket)",
                flush=True,
            )
    robots: dict = {}
    testbed = None
    try:
        robots = start_robots(world, pdir, logs, robot_extra_args or (), env)
        if recorder is not None:
            # A message published before the recorder has matched its publisher is lost:
            # the robots publish from their first turn on, so the testbed, which gives
            # the turns, starts only once the recorder has seen every robot's topics.
            from ..recording import robot_published_topics

            if not recorder.wait_matched(robot_published_topics(world.robot_ids), 60.0):
                print(
                    "maslam: the recorder has not seen every robot's topics; the recording "
                    "may miss their first messages",
                    file=sys.stderr,
                )
            if live is not None and live.wait > 0:
                print(f"live view: waiting up to {live.wait:g} s for a client", flush=True)
                if not recorder.wait_for(["live subscribed"], live.wait):
                    print("live view: no client subscribed to every channel; running")
        tb_log = open(logs / "testbed.log", "w")
        testbed = subprocess.Popen(
            [testbed_exe, "--ros-args", "--params-file", str(pdir / "testbed.yaml")],
            stdout=tb_log,
            stderr=None if progress else tb_log,
            env=env,
        )
        code = testbed.wait()
    finally:
        # interrupted (Ctrl-C, SIGTERM) while the testbed runs: it is stopped too, or it
        # would outlive the run (found by hand: a killed run left it and both robots)
        stop_processes({**robots, **({} if testbed is None else {"testbed": testbed})})
        if recorder is not None:
            recorder_code = recorder.stop()
    if code != 0:
        raise LaunchError(f"testbed exited with status {code}; see {logs}/testbed.log")
    if recorder is not None and record:
        if recorder_code != 0:
            print(
                f"maslam: the recorder exited with status {recorder_code}; see "
                f"{logs}/recorder.log",
                file=sys.stderr,
            )
        else:
            from ..animate import write_run_animation

            write_run_animation(mcap_path, world, out / "run.gif")
            from ..report import write_report

            write_report(out)  # the testbed wrote it before the animation existed
    return json.loads((out / "summary.json").read_text())


class DdsProcesses:
    """The processes of a DDS run started by :func:`start_dds` (for fault tests)."""

    def __init__(self, testbed, robots: dict, logs: pathlib.Path):
        self.testbed, self.robots, self.logs = testbed, robots, logs

    def stop(self, timeout: float = 10.0) -> dict:
        """SIGINT every live process, SIGKILL what is left after ``timeout``; exit codes."""
        return stop_processes(
            {"testbed": self.testbed, **{f"robot{r}": p for r, p in self.robots.items()}}, timeout
        )


def start_dds(
    world,
    seed,
    rounds,
    out: pathlib.Path,
    overrides: dict,
    testbed_params: dict | None = None,
    per_robot: dict | None = None,
    domain: int | None = None,
    before_testbed: Callable[[], None] | None = None,
) -> DdsProcesses:
    """Start the processes of a DDS run as :func:`run_dds` does, without waiting for them.

    ``testbed_params`` (e.g. ``turn_timeout``) go to the testbed in a second parameter
    file; ``before_testbed()`` is called once the robots are started, before the testbed
    is (tests: another run's robots, a process without the key). The caller waits,
    kills, stops (:meth:`DdsProcesses.stop`) and reads ``<out>/summary.json``; no
    recording.
    """
    env = child_env(domain)
    out.mkdir(parents=True, exist_ok=True)
    pdir = write_params(out, world, overrides, seed, rounds, progress=False, per_robot=per_robot)
    extra = pdir / "testbed_extra.yaml"
    auth.write_private(
        extra,
        params_yaml({"/testbed": {"ros__parameters": dict(testbed_params or {})}}, False),
    )
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    robots = start_robots(world, pdir, logs, env=env)
    if before_testbed is not None:
        try:
            before_testbed()
        except BaseException:
            stop_processes(robots)
            raise
    cmd = [
        executable("maslam_testbed", "testbed"),
        "--ros-args",
        "--params-file",
        str(pdir / "testbed.yaml"),
    ]
    if testbed_params:
        cmd += ["--params-file", str(extra)]
    with open(logs / "testbed.log", "w") as log:
        testbed = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    return DdsProcesses(testbed, robots, logs)
