"""report.html: self-contained, escaped, and rendered by a real browser.

The page of a real in-process run and of a real Monte Carlo is opened in headless
Chromium (Debian's ``chromium``, ``tests/headless.py``): no console error, no exception,
no request but the file itself and its ``data:`` images, every image decoded
(``naturalWidth > 0``), one per image file the run wrote, and the tables show
summary.json's (consistency.json's) values, compared exactly through each cell's
``data-value`` and as shown to their printed precision. Strings from the run (a world
named with markup) come out as text, never as markup."""

import json
import math
import pathlib

import pytest

from conftest import WORLDS
from headless import Chromium, chromium_path

from maslam_testbed import report
from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.montecarlo import run_montecarlo
from maslam_testbed.world import load_world

NO_BROWSER = (
    "chromium not installed (make test installs Debian's chromium when run as root; "
    "apt-get install -y chromium)"
)
needs_browser = pytest.mark.skipif(chromium_path() is None, reason=NO_BROWSER)

PAGE_STATE = """JSON.stringify({
  images: [...document.images].map(i => ({file: i.dataset.file, complete: i.complete,
    width: i.naturalWidth, src: i.src.slice(0, 22)})),
  tables: Object.fromEntries([...document.querySelectorAll('table')].map(t => [t.id,
    Object.fromEntries([...t.querySelectorAll('tr[data-key]')].map(r => [r.dataset.key,
      [...r.querySelectorAll('td')].map(c => ({text: c.textContent,
        value: c.dataset.value === undefined ? null : c.dataset.value}))]))])),
  scripts: document.scripts.length,
  title: document.title})"""


@pytest.fixture(scope="module")
def browser():
    if chromium_path() is None:
        pytest.skip(NO_BROWSER)
    with Chromium() as b:
        yield b


def rendered(browser, path: pathlib.Path) -> dict:
    seen = browser.open(path.resolve().as_uri())
    assert seen["errors"] == [], seen["errors"]
    others = [u for u in seen["requests"] if not u.startswith("data:")]
    assert others == [path.resolve().as_uri()], others  # nothing fetched from anywhere
    state = json.loads(browser.evaluate(PAGE_STATE))
    assert state["scripts"] == 0
    for img in state["images"]:
        assert img["complete"] and img["width"] > 0, img
        assert img["src"].startswith("data:image/"), img
    return state


def shown_equals(cell: dict, expected) -> None:
    """A number cell holds ``expected`` exactly and shows it to its printed digits."""
    if expected is None or (isinstance(expected, float) and not math.isfinite(expected)):
        assert cell["value"] is None and cell["text"] == "-", cell
        return
    assert float(cell["value"]) == float(expected), (cell, expected)
    digits = len(cell["text"].partition(".")[2])
    assert abs(float(cell["text"]) - expected) <= 0.5 * 10.0**-digits + 1e-12, (cell, expected)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny_run")
    world = load_world(WORLDS / "tiny.yaml")
    summary = run_in_process_cmd(world, 3, 30, out, {"fusion": "exact"}, progress=False)
    return out, json.loads((out / "summary.json").read_text()), summary


@needs_browser
def test_run_report_renders_with_the_summary(browser, tiny_run):
    out, summary, _ = tiny_run
    state = rendered(browser, out / "report.html")
    files = [n for n, _, _ in report.RUN_IMAGES if (out / n).exists()]
    assert files == ["map.png", "coverage.png"]  # in-process: no recording, no run.gif
    assert [i["file"] for i in state["images"]] == files
    run = state["tables"]["run"]
    assert run["world"][0]["text"] == summary["world"] == "tiny"
    for key in ("seed", "rounds", "rounds_requested", "wall_s", "world_coverage"):
        shown_equals(run[key][0], summary[key])
    assert run["status"][0]["text"] == summary["health"]["status"] == "clean"
    assert run["mode"][0]["text"] == "in-process"
    robots = state["tables"]["robots"]
    assert sorted(robots) == [f"robot{r['id']}" for r in summary["robots"]]
    for r in summary["robots"]:
        cells = robots[f"robot{r['id']}"]
        shown_equals(cells[0], r["id"])
        shown_equals(cells[2], r["pose_error"]["xy"])
        shown_equals(cells[3], r["pose_error"]["heading"])
        shown_equals(cells[4], r["landmarks_known"])
        shown_equals(cells[5], r["landmark_rmse"])
        shown_equals(cells[6], r["nees"]["pose"] / r["nees"]["pose_dof"])
        shown_equals(cells[9], r["collisions"])
        shown_equals(cells[10], r["coverage"]["own"])
        origins = cells[15]["text"]
        assert len(r["origins"]) >= 1  # tiny's robots meet
        for o in r["origins"]:
            assert f"O{o['of']}: {o['error']:.3f} m" in origins and o["how"] in origins


@needs_browser
def test_montecarlo_report_renders_its_consistency(browser, tmp_path):
    world = load_world(WORLDS / "tiny.yaml")
    result = run_montecarlo(world, runs=3, rounds=15, seed=0, out=tmp_path, progress=False)
    assert (tmp_path / "report.html").exists()
    state = rendered(browser, tmp_path / "report.html")
    assert [i["file"] for i in state["images"]] == ["consistency.png"]
    table = state["tables"]["consistency"]
    assert list(table) == list(result["summary"])  # pose, landmarks, map, origins, NIS
    assert any(k.endswith("/nis") for k in table) and any("origin" in k for k in table)
    for key, s in result["summary"].items():
        cells = table[key]
        assert cells[0]["text"] == key
        shown_equals(cells[1], s["steps"])
        shown_equals(cells[2], s["fraction_inside"])
        shown_equals(cells[5], s["mean_anees"])
        shown_equals(cells[6], s["median_bounds"][0])
        shown_equals(cells[7], s["median_bounds"][1])
        assert cells[8]["text"] == s["verdict"]
    final = state["tables"]["final"]
    for key, f in result["final"].items():
        shown_equals(final[key][1], f["mean_pose_error_xy"])


@needs_browser
def test_strings_from_the_run_stay_text(browser, tiny_run, tmp_path):
    out, summary, _ = tiny_run
    hostile = '<img src=x onerror="console.error(1)"><script>console.error(2)</script>&amp;'
    summary = dict(summary, world=hostile, world_file=hostile, run_id=hostile)
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    page = report.write_report(tmp_path)
    html_text = page.read_text()
    assert "<script" not in html_text and "<img src=x" not in html_text
    state = rendered(browser, page)  # no console error: nothing of it ran
    assert state["images"] == []  # no image files here, and none made from the name
    assert state["tables"]["run"]["world"][0]["text"] == hostile
    assert state["tables"]["run"]["run_id"][0]["text"] == hostile
    assert state["title"] == f"MASLAM run: {hostile}, seed {summary['seed']}"


def test_every_image_is_embedded(tiny_run):
    """Without a browser too: each image of the page is its file's bytes as a data URI,
    and the page names nothing outside itself."""
    import base64
    import re

    out, _, _ = tiny_run
    page = (out / "report.html").read_text()
    srcs = re.findall(r'<img src="([^"]*)" alt="[^"]*" data-file="([^"]*)"', page)
    assert [f for _, f in srcs] == ["map.png", "coverage.png"]
    for src, name in srcs:
        head, _, data = src.partition(",")
        assert head == "data:image/png;base64"
        assert base64.b64decode(data) == (out / name).read_bytes()
    assert not re.search(r"(href|src)=\"(?!data:)", page)
    assert "http://" not in page and "https://" not in page
