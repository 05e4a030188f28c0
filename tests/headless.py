"""Headless Chromium over its DevTools protocol (CDP), for the report test and its picture.

Why CDP with the ``websockets`` package and not Playwright: Debian's ``chromium`` is all
it needs (one small pure-Python client, the one the live-view test also uses as its
Foxglove client), while Playwright brings a ~40 MB driver of its own (Node), wants its
own browser builds by default and ties its version to the browser's protocol.

:class:`Chromium` starts ``/usr/bin/chromium`` (or ``$CHROMIUM``) with a fresh profile,
``--remote-debugging-port=0`` (it writes the port and the browser's websocket path to
``DevToolsActivePort`` in the profile),
opens one page target and talks to it over one flattened session. :meth:`Chromium.open`
loads a URL and returns what the page said on the way: console messages, uncaught
exceptions, log entries (CSP violations and failed loads are reported there) and every
request the page made.

    python tests/headless.py screenshot runs/latest/report.html docs/report.png [HEIGHT]

writes a screenshot of the page from its top (all of it, or HEIGHT CSS pixels): the
README's picture of the report.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--remote-debugging-port=0",
    "--window-size=1300,900",
]


def chromium_path():
    """The browser, or None (``make test`` installs Debian's ``chromium`` when root)."""
    return os.environ.get("CHROMIUM") or shutil.which("chromium")


class Chromium:
    def __init__(self, exe: str | None = None, timeout: float = 30.0):
        from websockets.sync.client import connect

        self.exe = exe or chromium_path()
        if not self.exe:
            raise FileNotFoundError("chromium not found (apt-get install -y chromium)")
        self.timeout = timeout
        self.profile = pathlib.Path(tempfile.mkdtemp(prefix="maslam-chromium-"))
        self.log = open(self.profile.with_suffix(".log"), "w+")
        self.proc = subprocess.Popen(
            [self.exe, *FLAGS, f"--user-data-dir={self.profile}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=self.log,
        )
        url = self._devtools_url()
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(url, max_size=None, open_timeout=timeout, proxy=None)
        )
        self._id = 0
        self.events: list = []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable", session=True)

    def _devtools_url(self) -> str:
        port_file = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline and self.proc.poll() is None:
            lines = port_file.read_text().split() if port_file.exists() else []
            if len(lines) >= 2:  # written whole once the server listens: port, path
                return f"ws://127.0.0.1:{lines[0]}{lines[1]}"
            time.sleep(0.05)
        self.log.seek(0)
        said = self.log.read()
        self.close()
        raise RuntimeError(f"chromium did not start its DevTools server:\n{said}")

    def call(self, method: str, session: bool = False, **params):
        """Send one command and wait for its answer; events meanwhile go to ``events``."""
        self._id += 1
        msg: dict = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        self.ws.send(json.dumps(msg))
        deadline = time.monotonic() + self.timeout
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str):
        deadline = time.monotonic() + self.timeout
        while True:
            for i, e in enumerate(self.events):
                if e.get("method") == method:
                    return self.events.pop(i)
            self.events.append(
                json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            )

    def open(self, url: str) -> dict:
        """Load ``url`` and wait for its load event; what the page reported meanwhile."""
        self.events.clear()
        self.call("Page.navigate", session=True, url=url)
        self.wait_event("Page.loadEventFired")
        self.evaluate("1")  # let queued console and log events arrive
        errors, requests = [], []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                errors.append(("console", [a.get("value") for a in p.get("args", [])]))
            elif m == "Runtime.exceptionThrown":
                errors.append(("exception", p.get("exceptionDetails", {}).get("text")))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                errors.append(("log", p["entry"].get("text")))
            elif m == "Network.requestWillBeSent":
                requests.append(p.get("request", {}).get("url", ""))
        return {"errors": errors, "requests": requests}

    def evaluate(self, expression: str):
        """The JSON value of a JavaScript expression in the page."""
        r = self.call("Runtime.evaluate", session=True, expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"evaluate: {r['exceptionDetails']}")
        return r["result"].get("value")

    def screenshot(self, path, max_height: float = float("inf")) -> None:
        """The page from its top, ``max_height`` CSS pixels at most, as a PNG file."""
        metrics = self.call("Page.getLayoutMetrics", session=True)
        size = dict(metrics.get("cssContentSize") or metrics["contentSize"])
        size["height"] = min(size["height"], max_height)
        shot = self.call(
            "Page.captureScreenshot",
            session=True,
            format="png",
            captureBeyondViewport=True,
            clip={"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1},
        )
        pathlib.Path(path).write_bytes(base64.b64decode(shot["data"]))

    def close(self):
        try:
            if getattr(self, "_stack", None) is not None:
                self._stack.close()
        finally:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
            self.log.close()
            pathlib.Path(self.log.name).unlink(missing_ok=True)
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main(argv) -> int:
    if len(argv) not in (3, 4) or argv[0] != "screenshot":
        print(
            "usage: python tests/headless.py screenshot REPORT.html OUT.png [HEIGHT]",
            file=sys.stderr,
        )
        return 2
    with Chromium() as browser:
        seen = browser.open(pathlib.Path(argv[1]).resolve().as_uri())
        if seen["errors"]:
            print(f"page errors: {seen['errors']}", file=sys.stderr)
            return 1
        browser.screenshot(argv[2], float(argv[3]) if len(argv) == 4 else float("inf"))
    print(f"wrote {argv[2]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
