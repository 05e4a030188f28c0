"""Bad command lines and bad world files: one line naming the problem, exit status 2,
no traceback, nothing written. Each case runs the real `./maslam` entry point."""

import re
import subprocess

import pytest
import yaml

from conftest import TOP, WORLDS

MASLAM = str(TOP / "maslam")
TINY = str(WORLDS / "tiny.yaml")


def maslam(*args, cwd=None):
    return subprocess.run([MASLAM, *args], capture_output=True, text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "the following arguments are required: COMMAND"),
        (["fly"], "invalid choice: 'fly'"),
        (["run"], "the following arguments are required: --world"),
        (
            ["run", "--world", TINY, "--rounds", "0"],
            "--rounds: expected a positive integer, got '0'",
        ),
        (
            ["run", "--world", TINY, "--rounds", "ten"],
            "--rounds: expected a positive integer, got 'ten'",
        ),
        (["run", "--world", TINY, "--seed", "-1"], "--seed: expected an integer >= 0, got '-1'"),
        (
            ["run", "--world", TINY, "--coverage-stop", "1.5"],
            "--coverage-stop: expected a number in (0, 1]",
        ),
        (["run", "--world", TINY, "--fusion", "magic"], "--fusion: invalid choice: 'magic'"),
        (["run", "--world", TINY, "--in-process", "--bogus"], "unrecognized arguments: --bogus"),
        (["montecarlo", "--world", TINY, "--runs", "0"], "--runs: expected a positive integer"),
        (["bench", "--section", "gpu"], "--section: invalid choice: 'gpu'"),
    ],
)
def test_bad_command_lines(args, message, tmp_path):
    out = maslam(*args, cwd=tmp_path)
    assert out.returncode == 2, out
    assert message in out.stderr, out.stderr
    assert "Traceback" not in out.stderr + out.stdout
    assert not list(tmp_path.iterdir())  # nothing written


def world_variant(tmp_path, edit, name="bad.yaml"):
    data = yaml.safe_load((WORLDS / "tiny.yaml").read_text())
    edit(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _set(path, value):
    def edit(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (_set(["noise", "sensor", "sigma"], -0.1), "noise.sensor.sigma: must be > 0"),
        (_set(["radio", "range"], 0.0), "radio.range: must be > 0"),
        (
            lambda d: d["robots"][0].update(start=d["landmarks"][0]["circle"]["center"]),
            "overlaps",
        ),  # robot placed on landmark 1
        (_set(["robots", 0, "start"], [50.0, 4.0]), "robots[0].start"),  # out of bounds
        (_set(["landmarks", 1, "id"], 1), "duplicate"),
        (_set(["bounds"], [10.0, 0.0, 5.0, 15.0]), "bounds"),
        (lambda d: d.pop("robots"), "robots"),
        (_set(["robots", 0, "commands"], [["jump", 1.0]]), "robots[0].commands"),
    ],
)
def test_bad_world_files(edit, message, tmp_path):
    path = world_variant(tmp_path, edit)
    out_dir = tmp_path / "out"
    for mode in (["--in-process"], []):
        out = maslam("run", "--world", str(path), "--out", str(out_dir), *mode)
        assert out.returncode == 2, out
        assert str(path) in out.stderr and message in out.stderr, out.stderr
        assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
        assert not out_dir.exists()  # refused before anything started


def test_not_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "garbage.yaml"
    bad.write_text("robots: [unclosed\n")
    out = maslam("run", "--world", str(bad), "--in-process")
    assert out.returncode == 2 and "garbage.yaml" in out.stderr and "Traceback" not in out.stderr
    out = maslam("run", "--world", str(tmp_path / "nope.yaml"), "--in-process")
    assert out.returncode == 2 and "nope.yaml" in out.stderr and "Traceback" not in out.stderr


def test_maslam_test_runs_only_the_files_it_is_given():
    """`./maslam test FILE` runs that file's tests, not the suite with them: pytest runs
    every path it is given, so the suite's folder goes only when no path is named."""
    out = maslam("test", "tests/test_worldgen.py", "-k", "parse_size", "-n", "0", cwd=TOP)
    assert out.returncode == 0, out.stdout[-2000:]
    found = re.search(r"1 passed, (\d+) deselected", out.stdout)
    assert found, out.stdout[-500:]
    assert int(found.group(1)) < 50  # that file's other tests, not the suite's 1,400
