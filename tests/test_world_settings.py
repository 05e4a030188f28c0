"""`--set KEY=VALUE` (maslam_testbed.world_settings) and the `concurrent_exchange` world key.

The reference for a setting is the same change made by hand to a copy of the file (text
appended, or the parsed mapping edited in the test), loaded by the plain loader: the
world a setting gives must be that world, field by field; a run with settings must be
the run of the edited file, number for number; a bad setting exits 2 naming it and
writes or removes nothing."""

import dataclasses
import json
import re
import subprocess

import numpy as np
import pytest
import yaml

from conftest import TOP, WORLDS
from maslam_testbed import cli, world_settings
from maslam_testbed.mc_pool import check_poolable
from maslam_testbed.runner import robot_parameters
from maslam_testbed.world import WorldError, load_world

MASLAM = str(TOP / "maslam")
TINY = WORLDS / "tiny.yaml"


def same_world(a, b) -> None:
    """Every field of two worlds equal, the file path aside (robots field by field:
    their starts are arrays)."""
    for f in dataclasses.fields(a):
        if f.name == "path":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "robots":
            assert len(x) == len(y)
            for r, s in zip(x, y):
                for g in dataclasses.fields(r):
                    u, v = getattr(r, g.name), getattr(s, g.name)
                    if isinstance(u, np.ndarray):
                        assert np.array_equal(u, v), (r.id, g.name)
                    else:
                        assert u == v, (r.id, g.name)
        else:
            assert x == y, f.name


def edited(tmp_path, source, extra_text="", edit=None, name="edited.yaml"):
    """A copy of ``source`` changed by hand: ``extra_text`` appended, ``edit(data)``."""
    text = source.read_text()
    if edit is not None:
        data = yaml.safe_load(text)
        edit(data)
        text = yaml.safe_dump(data)
    path = tmp_path / name
    path.write_text(text + ("\n" + extra_text if extra_text else ""))
    return path


# ------------------------------------------------------------------ the settings


def test_parse_reads_the_value_as_yaml():
    assert world_settings.parse("relay_hops=2") == (("relay_hops",), 2)
    assert world_settings.parse("compass=false") == (("compass",), False)
    assert world_settings.parse("sharing= lean") == (("sharing",), "lean")
    assert world_settings.parse("faults.bias=[0.3, 0]") == (("faults", "bias"), [0.3, 0])
    assert world_settings.parse("noise.sensor.sigma=0.01") == (("noise", "sensor", "sigma"), 0.01)
    # as a file reads it (YAML 1.1): "1e-2" is a string, which the loader then refuses
    assert world_settings.parse("noise.sensor.sigma=1e-2")[1] == "1e-2"


@pytest.mark.parametrize(
    "text, message",
    [
        ("relay_hops", "must be KEY=VALUE"),
        ("=2", "must be KEY=VALUE"),
        ("faults..bias=1", "empty key"),
        ("sharing=", "no value"),
        ("sharing=[", "not valid YAML"),
    ],
)
def test_bad_settings_are_refused(text, message):
    with pytest.raises(world_settings.SettingError, match=message):
        world_settings.apply({"name": "w"}, [text])


def test_apply_copies_makes_mappings_and_lets_the_later_setting_win():
    data = {"name": "w", "noise": {"motion": {"forward": 0.05, "turn": 0.02}}}
    out = world_settings.apply(
        data, ["noise.motion.forward=0.1", "faults.clutter=1", "relay_hops=1", "relay_hops=3"]
    )
    assert out == {
        "name": "w",
        "noise": {"motion": {"forward": 0.1, "turn": 0.02}},
        "faults": {"clutter": 1},
        "relay_hops": 3,
    }
    assert data["noise"]["motion"]["forward"] == 0.05 and "faults" not in data  # a copy


def test_list_items_are_reached_by_id_and_nothing_else():
    data = yaml.safe_load((WORLDS / "courtyard.yaml").read_text())
    out = world_settings.apply(data, ["robots.2.sensor.range=4", "landmarks.3.unique=true"])
    robot2 = next(r for r in out["robots"] if r["id"] == 2)
    assert robot2["sensor"] == {"range": 4}
    assert next(lm for lm in out["landmarks"] if lm["id"] == 3)["unique"] is True
    # everything else as it was
    for key in ("robots", "landmarks"):
        changed = [a != b for a, b in zip(data[key], out[key])]
        assert sum(changed) == 1 and len(data[key]) == len(out[key])
    for text, message in [
        ("robots.sensor=1", "robots is a list: name an item by its id"),
        ("robots.2=1", "robots is a list: name an item by its id"),
        ("robots.x.heading=1", "an item of robots is named by its id"),
        ("robots.9.heading=1", "robots has no id 9 (ids: 1, 2, 3)"),
        ("name.x=1", "name is a str, not a mapping"),
    ]:
        with pytest.raises(world_settings.SettingError, match=re.escape(message)):
            world_settings.apply(data, [text])


@pytest.mark.parametrize(
    "world, settings, by_hand, edit",
    [
        (
            "scale5.yaml",
            ["sharing=lean", "relay_hops=2", "relay_memory=30", "concurrent_exchange=true"],
            "sharing: lean\nrelay_hops: 2\nrelay_memory: 30\nconcurrent_exchange: true\n",
            None,
        ),
        (
            "courtyard.yaml",
            ["compass=false", "noise.sensor.model=dxdy_robot"],
            "compass: false\n",
            lambda data: data["noise"]["sensor"].update(model="dxdy_robot"),
        ),
        (
            "courtyard.yaml",
            ["landmark_ids=hidden", "faults.clutter=1", "faults.detection_probability=0.9"],
            "landmark_ids: hidden\nfaults: {clutter: 1, detection_probability: 0.9}\n",
            None,
        ),
        (
            "courtyard_scripted.yaml",
            ["robots.2.faults.bias=[0.5, 0.0]", "robots.3.sensor.range=4.5"],
            "",
            lambda data: [
                r.update(faults={"bias": [0.5, 0.0]})
                if r["id"] == 2
                else r.setdefault("sensor", {}).update(range=4.5)
                if r["id"] == 3
                else None
                for r in data["robots"]
            ],
        ),
    ],
)
def test_a_setting_gives_the_world_of_the_file_edited_by_hand(
    tmp_path, world, settings, by_hand, edit
):
    source = WORLDS / world
    changed, data = world_settings.load_with_settings(source, settings)
    reference = load_world(edited(tmp_path, source, by_hand, edit))
    same_world(changed, reference)
    # what a run writes reads back as the same world, and says where it came from
    written = world_settings.write_world(tmp_path / "out", data, source, settings)
    same_world(load_world(written), reference)
    head = written.read_text().splitlines()[: 1 + len(settings)]
    assert head == [f"# {source}, with:"] + [f"#   --set {s}" for s in settings]


def test_nested_setting_equals_the_edited_mapping(tmp_path):
    def edit(data):
        data["noise"]["motion"]["forward"] = 0.1
        data["noise"]["sensor"]["range"] = 4.0

    changed, _ = world_settings.load_with_settings(
        TINY, ["noise.motion.forward=0.1", "noise.sensor.range=4"]
    )
    same_world(changed, load_world(edited(tmp_path, TINY, edit=edit)))
    assert changed.motion.forward == 0.1 and changed.sensor.range == 4.0


def test_the_loader_checks_the_changed_world_and_names_the_setting():
    with pytest.raises(WorldError) as exc:
        world_settings.load_with_settings(TINY, ["relay_hops=2"])
    assert f"{TINY} with --set relay_hops=2: relay_hops: needs sharing: lean" in str(exc.value)
    with pytest.raises(WorldError, match="concurrent_exchange: must be true or false"):
        world_settings.load_with_settings(TINY, ["concurrent_exchange=1"])
    with pytest.raises(WorldError, match="motion: unknown key"):
        world_settings.load_with_settings(TINY, ["motion=1"])


def test_normalised_settings_compare_equal_across_spellings():
    assert world_settings.normalised(
        ["sharing= lean", "relay_hops=02", "faults.bias=[0.3,0]"]
    ) == [
        "sharing=lean",
        "relay_hops=2",
        "faults.bias=[0.3, 0]",
    ]


# ------------------------------------------------------------------ concurrent_exchange


def test_concurrent_exchange_reaches_every_robot_only_when_set():
    plain = load_world(WORLDS / "scale5.yaml")
    changed, _ = world_settings.load_with_settings(
        WORLDS / "scale5.yaml", ["concurrent_exchange=true"]
    )
    assert not plain.concurrent_exchange and changed.concurrent_exchange
    for spec in plain.robots:
        assert "concurrent_exchange" not in robot_parameters(plain, spec)  # the paper's
    for spec in changed.robots:
        assert robot_parameters(changed, spec)["concurrent_exchange"] is True


# ------------------------------------------------------------------ the command line


def _summary_numbers(path):
    s = json.loads((path / "summary.json").read_text())
    for key in ("wall_s", "world_file"):
        s.pop(key)
    return s


def test_a_run_with_settings_is_the_run_of_the_edited_file(tmp_path, capsys):
    settings = ["sharing=lean", "relay_hops=1", "concurrent_exchange=true"]
    by_hand = edited(tmp_path, TINY, "sharing: lean\nrelay_hops: 1\nconcurrent_exchange: true\n")
    a, b = tmp_path / "a", tmp_path / "b"
    argv = ["run", "--in-process", "--rounds", "8"]
    assert cli.main(
        [*argv, "--world", str(TINY), "--out", str(a)] + [f"--set={s}" for s in settings]
    ) in (0, 1)
    assert cli.main([*argv, "--world", str(by_hand), "--out", str(b)]) in (0, 1)
    assert "world.yaml" in capsys.readouterr().out
    summary = json.loads((a / "summary.json").read_text())
    assert summary["world_file"] == str(a / "world.yaml")
    assert _summary_numbers(a) == _summary_numbers(b)
    # and the plain world runs otherwise (the settings changed something)
    c = tmp_path / "c"
    assert cli.main([*argv, "--world", str(TINY), "--out", str(c)]) in (0, 1)
    assert _summary_numbers(c) != _summary_numbers(a)
    # the written world runs again, in its own folder too (its file kept), the same run
    before = _summary_numbers(a)
    assert cli.main([*argv, "--world", str(a / "world.yaml"), "--out", str(a)]) in (0, 1)
    assert (a / "world.yaml").exists() and _summary_numbers(a) == before
    # a run of another world in a reused folder leaves no world.yaml of the earlier run
    assert cli.main([*argv, "--world", str(TINY), "--out", str(a)]) in (0, 1)
    assert not (a / "world.yaml").exists()


@pytest.mark.parametrize(
    "settings, message",
    [
        (["relay_hops=2"], "with --set relay_hops=2: relay_hops: needs sharing: lean"),
        (["robots.start=1"], "robots is a list"),
        (["sharing"], "must be KEY=VALUE"),
    ],
)
def test_a_bad_setting_exits_2_and_touches_nothing(tmp_path, settings, message):
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}")  # an earlier run's: kept
    args = [f"--set={s}" for s in settings]
    for cmd in (["run", "--in-process"], ["montecarlo", "--runs", "1"]):
        p = subprocess.run(
            [MASLAM, *cmd, "--world", str(TINY), "--out", str(out), *args],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert p.returncode == 2, p
        assert message in p.stderr and "Traceback" not in p.stderr + p.stdout
        assert sorted(f.name for f in out.iterdir()) == ["summary.json"]
        assert (out / "summary.json").read_text() == "{}"


def test_settings_are_refused_for_a_hosts_part(tmp_path):
    p = subprocess.run(
        [MASLAM, "run", "--world", str(TINY), "--out", str(tmp_path / "o"), "--params-only",
         "--domain", "7", "--set", "compass=false"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2 and "--set is for runs on one host" in p.stderr, p
    assert not (tmp_path / "o").exists()


def test_a_monte_carlo_keeps_its_settings_and_pools_only_with_the_same(tmp_path, capsys):
    base = ["montecarlo", "--world", str(TINY), "--runs", "1", "--rounds", "4"]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert cli.main([*base, "--out", str(a), "--set", "noise.motion.forward=0.1"]) == 0
    assert (
        cli.main([*base, "--seed", "1", "--out", str(b), "--set=noise.motion.forward=0.10"]) == 0
    )
    assert cli.main([*base, "--seed", "2", "--out", str(c)]) == 0
    assert "--set noise.motion.forward=0.1" in capsys.readouterr().out
    results = []
    for d in (a, b, c):
        r = json.loads((d / "consistency.json").read_text())
        r["_path"] = str(d)
        results.append(r)
    assert results[0]["world_set"] == results[1]["world_set"] == ["noise.motion.forward=0.1"]
    assert "--set noise.motion.forward=0.1" in (a / "report.html").read_text()
    assert "--set" not in (c / "report.html").read_text()
    assert "world_set" not in results[2]
    same_world(
        load_world(a / "world.yaml"),
        load_world(
            edited(tmp_path, TINY, edit=lambda d: d["noise"]["motion"].update(forward=0.1))
        ),
    )
    check_poolable(results[:2])  # one experiment
    with pytest.raises(ValueError, match="world_set"):
        check_poolable([results[0], results[2]])
    assert cli.main(["pool", str(a), str(b), "--out", str(tmp_path / "p")]) == 0
    pooled = json.loads((tmp_path / "p" / "consistency.json").read_text())
    assert pooled["world_set"] == ["noise.motion.forward=0.1"] and pooled["runs"] == 2
    # a later Monte Carlo of the plain world in one of those folders leaves no world.yaml
    assert cli.main([*base, "--seed", "3", "--out", str(b)]) == 0
    assert not (b / "world.yaml").exists()


def test_a_generated_world_with_settings_is_the_plain_one_changed(tmp_path):
    """`./maslam world --set`: the file loads as the world generated without settings
    with the same settings applied (through the loader's path for --set), and its header
    says how to make it again; a bad setting writes nothing."""
    gen = ["world", "--robots", "3", "--size", "30x20", "--seed", "2"]
    settings = ["sharing=lean", "relay_hops=2", "robots.3.faults.bias=[0.5, 0.0]"]
    plain, changed = tmp_path / "plain.yaml", tmp_path / "changed.yaml"
    assert cli.main([*gen, "--out", str(plain)]) == 0
    assert cli.main([*gen, "--out", str(changed)] + [f"--set={s}" for s in settings]) == 0
    reference, _ = world_settings.load_with_settings(plain, settings)
    world = load_world(changed)
    same_world(world, reference)
    assert world.sharing == "lean" and world.relay_hops == 2
    assert tuple(world.robot_by_id(3).faults.bias) == (0.5, 0.0)
    assert tuple(world.robot_by_id(1).faults.bias) == (0.0, 0.0)  # the others as generated
    first = changed.read_text().splitlines()[0]
    assert first.endswith(" --seed 2" + "".join(f" --set {s}" for s in settings))
    bad = tmp_path / "bad.yaml"
    p = subprocess.run(
        [MASLAM, *gen, "--out", str(bad), "--set", "relay_hops=2"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2 and "relay_hops: needs sharing: lean" in p.stderr, p
    assert not bad.exists()
