"""Test hosts on one machine: network namespaces on a bridge of their own, with delay and
loss on the robots' links emulated in user space.

The lab (:class:`NetLab`) is one *switch* namespace holding a Linux bridge, and one
namespace per host (``testbed``, ``robot1``, ...), each with one interface ``eth0`` in a
private range of its own (``10.<b>.<c>.0/24``, drawn per lab) and no route anywhere but
that subnet (and multicast, on ``eth0``, for DDS discovery). Nothing is created in the
caller's namespace: every interface lives in a namespace of the lab, so deleting the
namespaces removes everything, and no packet can leave the machine.

- A clean host (the testbed) is a veth pair: ``eth0`` in its namespace, the peer on the
  bridge.
- A lossy host (a robot) is two TAP devices, ``eth0`` in its namespace and ``t<host>`` on
  the bridge, joined by :func:`forward`, a small process of ours that copies every frame
  from one to the other after ``delay`` seconds and drops each frame with probability
  ``loss``, independently per direction, from a seeded generator. This kernel has no
  ``tc netem`` (no qdiscs, no modules), hence the user-space link. A TAP device that is
  not persistent disappears with the last descriptor open on it, so the links go when
  the forwarder does, whatever ended it.

Delay and loss are per link and per direction: a frame between a robot and the testbed
crosses one lossy link (``delay``, ``loss``); between two robots it crosses two
(``2 delay``, ``1 - (1 - loss)^2``).

Clean-up: :meth:`NetLab.close` (also on ``with``, at interpreter exit and on SIGTERM /
SIGINT / SIGHUP while the lab exists) stops the processes started in the lab and the
forwarder and deletes the namespaces; names carry the creating process id and a random
tag, so two labs never collide. :func:`unavailable` says why a lab cannot be made here
(not root, no ``ip``, no ``/dev/net/tun``, namespaces refused), for a test to skip.
"""

from __future__ import annotations

import atexit
import ctypes
import fcntl
import heapq
import json
import os
import pathlib
import random
import secrets
import selectors
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Optional

IP = shutil.which("ip") or "/usr/sbin/ip"
CLONE_NEWNET = 0x40000000
TUNSETIFF = 0x400454CA
IFF_TAP, IFF_NO_PI = 0x0002, 0x1000
MTU = 1500
NETNS_DIR = pathlib.Path("/run/netns")


@dataclass(frozen=True)
class LinkSpec:
    delay: float = 0.0  # s, one way, each direction
    loss: float = 0.0  # probability that a frame is dropped, each direction


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([IP, *args], capture_output=True, text=True, check=check)


def unavailable() -> Optional[str]:
    """Why a lab cannot be made on this machine, or None when it can."""
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN, CAP_SYS_ADMIN)"
    if not os.access(IP, os.X_OK):
        return f"iproute2 not found ({IP}); make setup installs it"
    if not os.path.exists("/dev/net/tun"):
        return "/dev/net/tun is missing: no TAP devices for the lossy links"
    name = f"mhprobe{os.getpid()}"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


# ------------------------------------------------------------------ the forwarder
def _setns(name: str) -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    with open(NETNS_DIR / name) as f:
        if libc.setns(f.fileno(), CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns {name}")


def _open_tap(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TAP | IFF_NO_PI))
    return fd


def forward(spec: dict) -> int:
    """The forwarder process (``python -m maslam_testbed.netlab forward SPEC_JSON``).

    ``spec``: ``{"seed": s, "links": [{"host_ns", "switch_ns", "host_if", "switch_if",
    "delay", "loss"}, ...]}``. Creates both TAP devices of every link (in their
    namespaces), prints ``ready``, then copies frames until SIGTERM or stdin closes.
    Frame ``k`` of a direction is dropped when the direction's generator (seeded by
    ``seed``, the link and the direction) draws below ``loss``; the others are written
    ``delay`` s after they were read, in order."""
    ends = {}  # fd -> (peer fd, delay, loss, rng)
    for i, link in enumerate(spec["links"]):
        _setns(link["host_ns"])
        host_fd = _open_tap(link["host_if"])
        _setns(link["switch_ns"])
        switch_fd = _open_tap(link["switch_if"])
        d, p = float(link["delay"]), float(link["loss"])
        seed = int(spec["seed"])
        ends[host_fd] = (switch_fd, d, p, random.Random(f"{seed}/{i}/up"))
        ends[switch_fd] = (host_fd, d, p, random.Random(f"{seed}/{i}/down"))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print("ready", flush=True)
    sel = selectors.DefaultSelector()
    for fd in ends:
        sel.register(fd, selectors.EVENT_READ)
    sel.register(sys.stdin, selectors.EVENT_READ)
    queue: list = []  # (due, seq, fd, frame)
    seq = 0
    counts = {"frames": 0, "dropped": 0, "unwritten": 0, "bytes": 0, "largest": 0}
    try:
        _forward_loop(sel, ends, queue, seq, counts)
    finally:  # what crossed the links, for the lab's owner (NetLab.stats)
        print(json.dumps(counts), flush=True)
    return 0


def _forward_loop(sel, ends, queue, seq, counts) -> None:
    while True:
        timeout = None if not queue else max(0.0, queue[0][0] - time.monotonic())
        for key, _ in sel.select(timeout):
            if key.fileobj is sys.stdin:
                if not sys.stdin.readline():
                    return  # the lab went away
                continue
            fd = int(key.fd)
            peer, delay, loss, rng = ends[fd]
            while True:
                try:
                    frame = os.read(fd, MTU + 64)
                except BlockingIOError:
                    break
                counts["frames"] += 1
                counts["bytes"] += len(frame)
                counts["largest"] = max(counts["largest"], len(frame))
                if loss > 0.0 and rng.random() < loss:
                    counts["dropped"] += 1
                    continue
                heapq.heappush(queue, (time.monotonic() + delay, seq, peer, frame))
                seq += 1
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, fd, frame = heapq.heappop(queue)
            try:
                os.write(fd, frame)
            except OSError:
                counts["unwritten"] += 1  # the interface is down or full: a lost frame


# ------------------------------------------------------------------ the lab
_LABS: list = []


def _close_all(*_args) -> None:
    for lab in list(_LABS):
        lab.close()


def _on_signal(signum, frame):
    _close_all()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


class NetLab:
    """A switch namespace with a bridge, and hosts on it (see the module docstring).

    ``lab.add_host("testbed")`` gives a clean host, ``lab.add_host("robot1",
    LinkSpec(0.02, 0.05))`` a lossy one; :meth:`start_links` starts the forwarder once
    every host is added; :meth:`popen` starts a process in a host's namespace."""

    def __init__(self, seed: int = 0):
        self.tag = f"{os.getpid() % 100000}{secrets.token_hex(2)}"
        self.seed = int(seed)
        self.switch = f"mh{self.tag}sw"
        b = 16 + secrets.randbelow(200)
        c = secrets.randbelow(250)
        self.prefix = f"10.{b}.{c}"
        self.hosts: dict = {}  # name -> (namespace, address)
        self.lossy: list = []  # link specs for the forwarder
        self.procs: list = []
        self.forwarder: Optional[subprocess.Popen] = None
        self.stats: dict = {}  # the forwarder's counts once closed: frames, dropped, bytes
        self.closed = False
        _LABS.append(self)
        if len(_LABS) == 1:
            atexit.register(_close_all)
            for s in (signal.SIGTERM, signal.SIGHUP):
                signal.signal(s, _on_signal)
        self._namespaces: list = []
        self._add_namespace(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "type", "bridge", "mcast_snooping", "0")
        _ip("-n", self.switch, "link", "set", "br0", "up")

    def _add_namespace(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._namespaces.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")

    def namespace(self, host: str) -> str:
        return self.hosts[host][0]

    def address(self, host: str) -> str:
        return self.hosts[host][1]

    def add_host(self, name: str, link: Optional[LinkSpec] = None) -> str:
        """A host ``name`` with its own namespace and address; ``link`` None: a clean veth
        link, else a user-space link of that delay and loss. Returns its address."""
        ns = f"mh{self.tag}{len(self.hosts)}"
        address = f"{self.prefix}.{10 + len(self.hosts)}"
        self._add_namespace(ns)
        self.hosts[name] = (ns, address)
        if link is None:
            port = f"v{len(self.hosts)}"
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", port)
            _ip("-n", ns, "link", "set", port, "netns", self.switch)
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            self._configure(ns, address)
        else:
            self.lossy.append(
                {
                    "host": name,
                    "host_ns": ns,
                    "switch_ns": self.switch,
                    "host_if": "eth0",
                    "switch_if": f"t{len(self.hosts)}",
                    "delay": float(link.delay),
                    "loss": float(link.loss),
                    "address": address,
                }
            )
        return address

    def _configure(self, ns: str, address: str) -> None:
        _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
        _ip("-n", ns, "link", "set", "eth0", "mtu", str(MTU), "up")
        # DDS discovery multicasts to 239.255.0.1: on eth0, the subnet's only interface.
        _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def start_links(self, timeout: float = 10.0) -> None:
        """Start the forwarder of the lossy links and configure their interfaces."""
        if not self.lossy:
            return
        spec = json.dumps({"seed": self.seed, "links": self.lossy})
        self.forwarder = subprocess.Popen(
            [sys.executable, "-m", "maslam_testbed.netlab", "forward", spec],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.forwarder.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.forwarder.stdout, selectors.EVENT_READ)
        if not sel.select(timeout) or self.forwarder.stdout.readline().strip() != "ready":
            raise RuntimeError("the link forwarder did not start")
        for link in self.lossy:
            _ip("-n", self.switch, "link", "set", link["switch_if"], "master", "br0", "up")
            self._configure(link["host_ns"], link["address"])

    def popen(self, host: str, cmd: list, **kwargs) -> subprocess.Popen:
        """``cmd`` in ``host``'s namespace (``ip netns exec``), stopped by :meth:`close`."""
        p = subprocess.Popen([IP, "netns", "exec", self.namespace(host), *cmd], **kwargs)
        self.procs.append(p)
        return p

    def run(self, host: str, cmd: list, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run([IP, "netns", "exec", self.namespace(host), *cmd], **kwargs)

    def close(self) -> None:
        """Stop every process of the lab, then the forwarder, delete every namespace."""
        if self.closed:
            return
        self.closed = True
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10.0
        for p in self.procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.forwarder is not None:
            self.forwarder.terminate()
            try:
                rest, _ = self.forwarder.communicate(timeout=5.0)
                self.stats = json.loads(rest.strip().splitlines()[-1]) if rest.strip() else {}
            except subprocess.TimeoutExpired:
                self.forwarder.kill()
                self.forwarder.wait()
            except ValueError:
                pass
        for ns in reversed(self._namespaces):
            _ip("netns", "del", ns, check=False)
        if self in _LABS:
            _LABS.remove(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def leftovers() -> list:
    """Namespaces of labs whose creator is gone (for a check after tests)."""
    if not NETNS_DIR.exists():
        return []
    out = []
    for p in NETNS_DIR.iterdir():
        if p.name.startswith("mh") and not p.name.startswith("mhprobe"):
            out.append(p.name)
    return out


if __name__ == "__main__":
    if sys.argv[1:2] == ["forward"]:
        sys.exit(forward(json.loads(sys.argv[2])))
    print("usage: python -m maslam_testbed.netlab forward SPEC_JSON", file=sys.stderr)
    sys.exit(2)
