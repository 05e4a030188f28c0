"""Scale accounting (issue 14): bandwidth in summary.json, the scale benchmark's counts
(bytes new to the receiver, memory, percentiles), checked against counts kept another
way. No timing is asserted: timings are printed by the benchmark, as ratios."""

import numpy as np
import pytest
import yaml

from maslam_robot import entries
from maslam_robot.exchange import HeldMap, MapReply, MapRequest
from maslam_robot.fusion import GaussianMap
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.scale_bench import (
    changed_bytes,
    CountingPeers,
    format_scale_table,
    robot_memory,
    run_scale_bench,
    run_scale_world,
)
from maslam_testbed.world import load_world, world_from_dict
from maslam_testbed.worldgen import WorldSpec, generate_world, world_yaml

from conftest import WORLDS


def small_world(robots, seed=0):
    spec = WorldSpec(robots, 8.0 * robots, 16.0, seed=seed)
    return world_from_dict(yaml.safe_load(world_yaml(generate_world(spec))))


def test_summary_bandwidth_is_what_the_robots_received():
    world = load_world(WORLDS / "tiny.yaml")
    loop, cores = run_in_process(world, 1, 30)
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, 1, 30, "in-process", 0.0, loop, results)
    bw = summary["bandwidth"]
    received = [c.stats.bytes_received for c in cores.values()]
    assert bw["bytes_received"] == sum(received) > 0
    assert bw["bytes_per_round"] == sum(received) / 30
    assert bw["bytes_per_round_per_robot"] == sum(received) / 30 / len(cores)


def map_of(rid, version, m):
    """Robot rid's map: its origin and m - 1 landmarks."""
    ids = [entries.origin_id(rid)] + list(range(1, m))
    kinds = [entries.ORIGIN] + [entries.LANDMARK] * (m - 1)
    n = entries.state_dim(m)
    return GaussianMap(rid, version, np.zeros(n), np.eye(n), ids, kinds)


class Stub:
    def __init__(self, held=None, reply=None):
        self.held = held or {}
        self.reply = reply

    def handle_request(self, request):
        return self.reply


def test_counting_peers_tells_new_maps_from_copies_the_requester_holds():
    held = {3: HeldMap(map_of(3, 5, 4), 3), 4: HeldMap(map_of(4, 5, 4), 4)}
    maps = [map_of(2, 9, 3), map_of(3, 5, 4), map_of(4, 5, 5), map_of(5, 1, 2)]
    reply = MapReply(True, "", maps)
    peers = CountingPeers({1: Stub(held=held), 2: Stub(reply=reply)})
    got = peers.request(2, MapRequest(1))
    assert [M.robot_id for M in got.maps] == [2, 3, 4, 5]
    sizes = [M.payload_bytes() for M in maps]
    # robot 2's and 5's are not held, 4's has more entries than the copy held; 3's is
    # the very copy the requester holds
    assert peers.map_bytes == sum(sizes)
    assert peers.map_bytes_new == sizes[0] + sizes[2] + sizes[3]
    assert peers.bytes_total == reply.payload_bytes()
    assert peers.bytes_new == reply.payload_bytes() - sizes[1]
    # rows of entries the requester's copy lacks (x and P, the pose left out): robot 2
    # (n 9, none held): 81 - 9 + 9 - 3; robot 4 (n 13, 11 of its rows held):
    # 169 - 121 + 13 - 11; robot 5 (n 7, none held): 49 - 9 + 7 - 3; robot 3: none
    assert peers.entry_bytes_new == 8 * (78 + 50 + 44)
    assert peers.request(7, MapRequest(1)) is None  # no such robot: no reply, no count
    assert peers.bytes_total == reply.payload_bytes()


def test_scale_world_counts_agree_with_the_robots_own_counters():
    world = small_world(3)
    row = run_scale_world(world, seed=0, rounds=8)
    t = row["turn_ms"]
    assert 0.0 < t["median"] <= t["p99"] <= t["max"]
    assert row["robots"] == 3 and row["rounds"] == 8
    # bytes: what the robots counted themselves, per round and robot
    loop, cores = run_in_process(world, 0, 8, {"fusion": "exact"}, track_coverage=False)
    received = sum(c.stats.bytes_received for c in cores.values())
    assert row["bytes_per_round_per_robot"] == received / 8 / 3
    assert 0.0 <= row["new_bytes_per_round_per_robot"] <= row["bytes_per_round_per_robot"]
    # lean: the coverage bytes counted new in the part of the cells the merges added
    pair = small_world(2)  # (3 robots know no origin of another yet at round 8)
    lean = run_scale_world(pair, seed=0, rounds=8, sharing="lean")
    _, lean_cores = run_in_process(
        pair, 0, 8, {"fusion": "exact", "sharing": "lean"}, track_coverage=False
    )
    got = sum(c.coverage.received_cells for c in lean_cores.values())
    added = sum(c.coverage.received_cells_added for c in lean_cores.values())
    assert 0 < added < got
    assert lean["coverage_new_fraction"] == added / got
    # ... and in each robot's report (summary.json), only with lean sharing
    for rid, c in lean_cores.items():
        ex = core_result(c)["stats"]["exchanges"]
        assert ex["coverage_cells_received"] == c.coverage.received_cells
        assert ex["coverage_cells_added"] == c.coverage.received_cells_added
    assert "coverage_cells_received" not in core_result(cores[1])["stats"]["exchanges"]
    for c in cores.values():  # memory: at least the EKF and every held map
        floor = c.ekf.P.nbytes + sum(h.map.P.nbytes for h in c.held.values())
        assert robot_memory(c) >= floor


def test_scale_bench_ratios_and_table():
    result = run_scale_bench([small_world(2), small_world(3)], rounds=4)
    # three variants, alternating per world; ratios to the first world of each variant
    assert [(r["robots"], r["variant"]) for r in result["rows"]] == [
        (2, "full"),
        (2, "lean"),
        (2, "lean-h2"),
        (3, "full"),
        (3, "lean"),
        (3, "lean-h2"),
    ]
    assert [r["sharing"] for r in result["rows"]] == ["full", "lean", "lean"] * 2
    assert result["interleaved"]
    for mode in ("full", "lean", "lean-h2"):
        first, last = [r for r in result["rows"] if r["variant"] == mode]
        assert first["turn_ratio"]["mean"] == 1.0
        assert last["turn_ratio"]["mean"] == last["turn_ms"]["mean"] / first["turn_ms"]["mean"]
        cpu = [r["turn_cpu_ms"]["mean"] for r in (first, last)]
        assert last["turn_cpu_ratio"] == cpu[1] / cpu[0] and first["turn_cpu_ratio"] == 1.0
        for r in (first, last):  # a thread's CPU time within a turn is within its wall time
            assert 0.0 < r["turn_cpu_ms"]["mean"] <= r["turn_ms"]["mean"] * 1.001 + 0.05
        assert 0.0 < last["world_coverage"] <= 1.0 and last["coverage_overlap"] >= 0.0
    # cov new: the coverage cells the lean robots added, of those they received (their
    # own counters); polygon coverage (full) keeps no such counts: all of it new
    for r in result["rows"]:
        assert 0.0 <= r["coverage_new_fraction"] <= 1.0
        assert r["sharing"] == "lean" or r["coverage_new_fraction"] == 1.0
    assert result["rows"][1]["coverage_new_fraction"] < 1.0  # 2 robots, lean: received some
    text = format_scale_table(result)
    assert "interleaved" in text
    assert len(result["targets"]) == 9
    for name, ok in result["targets"].items():
        assert f"{'PASS' if ok else 'FAIL'}  {name}" in text


def test_interleaved_runs_count_what_the_same_runs_alone_count():
    """Each world of the interleaved benchmark (a process each, a round of each in turn)
    is the same computation as the world run alone in this process: every count the
    same (bytes, fused sizes, fusions, memory, coverage), only the times differ."""
    worlds = [small_world(2), small_world(3)]
    together = run_scale_bench(worlds, rounds=5, sharing=("lean", "lean-h2"))
    alone = run_scale_bench(worlds, rounds=5, sharing=("lean", "lean-h2"), interleave=False)
    assert not alone["interleaved"]
    timed = ("turn_ms", "turn_cpu_ms", "round_ms_per_robot", "peak_rss_mb", "turn_ratio",
             "turn_cpu_ratio")  # fmt: skip
    for a, b in zip(together["rows"], alone["rows"]):
        assert {k: v for k, v in a.items() if k not in timed} == {
            k: v for k, v in b.items() if k not in timed
        }
    assert [r["variant"] for r in together["rows"]] == ["lean", "lean-h2"] * 2


def test_a_failing_interleaved_run_is_named(monkeypatch):
    from maslam_testbed import scale_bench

    def broken(self):
        raise RuntimeError("planted")

    monkeypatch.setattr(scale_bench.ScaleRun, "play", broken)
    with pytest.raises(RuntimeError, match=r"scale2 \(lean\) failed:(.|\n)*planted"):
        run_scale_bench([small_world(2)], rounds=2, sharing=("lean",))
    with pytest.raises(ValueError, match="no such scale variant 'lean-h0'"):
        run_scale_bench([small_world(2)], rounds=2, sharing=("lean-h0",))


def test_changed_bytes_count_the_values_that_differ_and_the_new_entries_whole():
    held = map_of(3, 5, 4)  # origin and landmarks 1, 2, 3: n = 11
    M = map_of(3, 9, 5)  # ... and landmark 4: n = 13
    assert changed_bytes(M, None) == M.payload_bytes()
    # the same values where both hold them: only the new entry's rows and columns, and
    # its id, kind and shape
    assert changed_bytes(M, held) == 8 * (13 * 13 - 11 * 11 + 13 - 11) + 8 + 1 + 24
    M.x[5] = 1.0  # landmark 1's x
    M.P[5, 6] = M.P[6, 5] = 0.5
    M.P[0, 0] = 2.0
    assert changed_bytes(M, held) == 8 * (1 + 3 + 13 * 13 - 11 * 11 + 13 - 11) + 33
    # entries in another order are aligned by id
    perm = GaussianMap(3, 9, M.x.copy(), M.P.copy(), M.ids.copy(), M.kinds.copy())
    order = [0, 2, 1, 3, 4]
    cols = [0, 1, 2] + [c for j in order for c in entries.entry_columns(j)]
    perm.x, perm.P, perm.ids = M.x[cols], M.P[np.ix_(cols, cols)], M.ids[order]
    assert changed_bytes(perm, held) == changed_bytes(M, held)


def test_per_source_tool_counts_what_the_robots_count(monkeypatch):
    """tools/per_source.py's counts against the robots' own counters of the same run, and
    its patches undone afterwards."""
    import importlib.util

    from conftest import TOP
    from maslam_robot import coverage_grid, exchange, fusion
    from maslam_testbed import scale_bench

    spec = importlib.util.spec_from_file_location("per_source", TOP / "tools" / "per_source.py")
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    kept = (fusion._fuse_maps, coverage_grid.GridCoverage.decode, exchange.MapExchange.receive)
    seen = {}
    make = scale_bench.make_cores

    def keep(*a, **k):  # the run's robots, for their own counters
        seen["cores"] = make(*a, **k)
        return seen["cores"]

    monkeypatch.setattr(scale_bench, "make_cores", keep)
    c = tool.count_world(small_world(3), rounds=10)
    cores = seen["cores"].values()
    assert c["turns"] == 30
    assert c["answers"] == sum(k.stats.hard + k.stats.conditional for k in cores) > 0
    assert c["chain_steps"] + c["own_joins"] == sum(k.fusion.fuse_calls for k in cores) > 0
    assert c["cells"] == sum(k.coverage.received_cells for k in cores) > 0
    assert 0 < c["replaced"] <= sum(k.stats.answered for k in cores) * len(seen["cores"])
    assert kept == (
        fusion._fuse_maps,
        coverage_grid.GridCoverage.decode,
        exchange.MapExchange.receive,
    )


def test_the_bench_hands_relay_interval_to_the_lean_robots_only(monkeypatch):
    from maslam_testbed import scale_bench

    seen = []
    make = scale_bench.make_cores

    def recording(world, overrides=None):
        seen.append(dict(overrides or {}))
        return make(world, overrides)

    monkeypatch.setattr(scale_bench, "make_cores", recording)
    result = run_scale_bench([small_world(2)], rounds=3, relay_interval=30)
    # full, then lean, then lean with the two-hop horizon
    assert [o.get("relay_interval") for o in seen] == [None, 30, 30]
    assert [o["sharing"] for o in seen] == ["full", "lean", "lean"]
    assert [o.get("relay_hops") for o in seen] == [None, None, 2]
    assert result["relay_interval"] == 30
    assert "lean with relay_interval 30" in format_scale_table(result)
    seen.clear()
    run_scale_bench([small_world(2)], rounds=3)
    assert all("relay_interval" not in o for o in seen)


def test_the_scale_plot_draws_the_rows_against_the_robots(tmp_path):
    """The series plotted are the rows' own figures, per variant in the order of the
    robots, and the PNG is a real image with something drawn in it."""
    import matplotlib.image

    from maslam_testbed.scale_bench import plot_scale, scale_series

    result = run_scale_bench([small_world(3), small_world(2)], rounds=3)
    series = scale_series(result)
    assert list(series) == ["full", "lean", "lean-h2"]
    for variant, s in series.items():
        rows = sorted(
            (r for r in result["rows"] if r["variant"] == variant), key=lambda r: r["robots"]
        )
        assert s["robots"] == [2, 3]
        assert s["kB"] == [r["bytes_per_round_per_robot"] / 1e3 for r in rows]
        assert s["kB_new"] == [r["new_bytes_per_round_per_robot"] / 1e3 for r in rows]
        assert s["turn_ms"] == [r["turn_ms"]["mean"] for r in rows]
        assert s["arrays_mb"] == [r["memory_per_robot_mb"]["mean"] for r in rows]
    path = tmp_path / "scale.png"
    plot_scale(result, path)
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 300 and image.shape[1] > 1000
    assert float(image[..., :3].std()) > 0.05  # not a blank canvas
