"""Pool Monte Carlo results of disjoint seed sets into the result of all their runs.

``./maslam montecarlo --runs 50 --seed 0`` and ``--seed 50`` are runs 0-49 and 50-99 of
one experiment: ``./maslam pool A B --out C`` writes the consistency.json (and its plot
and report) that ``--runs 100 --seed 0`` would have written, without running anything.

Model. A consistency.json keeps, per series and step, the ANEES ``sum NEES / sum dof``
over its runs, that ``dof`` and the number of runs. Over disjoint sets of runs the sums
add: the pooled ANEES is ``sum_s anees_s dof_s / sum_s dof_s``, judged against the
chi-square bounds of the summed dof (:func:`maslam_robot.consistency.series_from_sums`,
the one rule of a single Monte Carlo). The same holds for the NIS series; per-run final
errors are joined by seed (mean and standard error of all of them), the counters and
the association counts add (precision and recall from the sums), and a mean over runs
is weighted by its runs. Equal to one Monte Carlo of all the runs up to rounding
(``tests/test_mc_pool.py`` compares them).

Why: with M = 50 the fraction of steps inside the 95 % bounds of one series spreads
widely between seed sets (its steps are correlated: a set whose runs happen to drift
stays out for many rounds), so a criterion judged on M = 50 passes or fails by the set.
Pooling gives the larger M of several sets, with bounds that tighten as ``1/sqrt(M)``.

Refused, with the reason and nothing written: a result that is not a Monte Carlo's
consistency.json, results of different worlds, round counts, fusion, ids (hidden, or the
oracle's: ``--oracle-ids`` keeps the world's name), overrides or ``--set`` settings of
the world, and seed sets that overlap (a run would count twice).
"""

from __future__ import annotations

import pathlib
from typing import Optional

import numpy as np

from maslam_robot.consistency import series_from_sums

from .montecarlo import (
    ASSOCIATION_RATES,
    RUN_COUNTERS,
    _finish_association,
    _series_stats,
    add_reference,
    format_result,
    overrides_besides_fusion,
    read_consistency,
    rmse_summary,
    series_json,
    write_outputs,
)


def read_result(path) -> dict:
    """A Monte Carlo's consistency.json (its directory or the file). ValueError with the
    reason when it is missing, unreadable or not a Monte Carlo's."""
    path, data = read_consistency(path)
    need = ("world", "runs", "rounds", "seed", "series", "final", "checks")
    missing = [k for k in need if not isinstance(data, dict) or k not in data]
    if missing:
        raise ValueError(f"{path}: not a Monte Carlo's consistency.json (no {', '.join(missing)})")
    data["_path"] = str(path)
    return data


def _landmark_ids(r: dict) -> str:
    """``hidden`` or ``known`` (the oracle's ids: ``--oracle-ids`` keeps the world's name);
    a result written before it was kept says it by its association counts."""
    if "landmark_ids" in r:
        return str(r["landmark_ids"])
    hidden = any(isinstance(f, dict) and "association" in f for f in r["final"].values())
    return "hidden" if hidden else "known"


def _seeds(r: dict) -> range:
    return range(int(r["seed"]), int(r["seed"]) + int(r["runs"]))


def _other_overrides(r: dict) -> Optional[dict]:
    """The parameters a result's runs were given besides ``fusion`` (checked by its own
    key): results written before montecarlo left it out of ``overrides`` keep it there,
    so a run given ``{"fusion": "exact"}`` and one given ``{}`` are one experiment."""
    o = r.get("overrides")
    return None if o is None else overrides_besides_fusion(o)


def check_poolable(results: list) -> None:
    """ValueError unless ``results`` are of one world, round count and fusion, on
    disjoint seeds."""
    if len(results) < 2:
        raise ValueError("pooling needs at least two Monte Carlo results")
    first = results[0]
    for r in results[1:]:
        for key, value in (
            ("world", lambda d: d.get("world")),
            ("rounds", lambda d: d.get("rounds")),
            ("fusion", lambda d: d.get("fusion")),
            ("landmark_ids", _landmark_ids),
            ("overrides", _other_overrides),
            ("world_set", lambda d: d.get("world_set", [])),
        ):
            a, b = value(r), value(first)
            if a != b and not (key == "overrides" and None in (a, b)):
                raise ValueError(
                    f"{r['_path']}: {key} {a!r}, but {first['_path']}: {b!r} (only runs of "
                    "one experiment pool)"
                )
    ordered = sorted(results, key=lambda r: int(r["seed"]))
    last = ordered[0]  # of the sets so far, the one that reaches farthest
    for b in ordered[1:]:
        sa, sb = _seeds(last), _seeds(b)
        if sb.start < sa.stop:
            raise ValueError(
                f"seeds {sb.start}-{sb.stop - 1} of {b['_path']} overlap seeds "
                f"{sa.start}-{sa.stop - 1} of {last['_path']}: a run would count twice"
            )
        last = b


def _pooled_series(results: list, key: str) -> dict:
    """The series ``key`` of all the runs: the sums of every result that has it."""
    steps = max(len(r["series"][key]["dof"]) for r in results if key in r["series"])
    nees, dof, runs = np.zeros(steps), np.zeros(steps, dtype=int), np.zeros(steps, dtype=int)
    for r in results:
        s = r["series"].get(key)
        if s is None:
            continue
        n = len(s["dof"])
        d = np.array(s["dof"], dtype=int)
        a = np.array([np.nan if v is None else v for v in s["anees"]], dtype=float)
        nees[:n] += np.where(d > 0, np.nan_to_num(a) * d, 0.0)
        dof[:n] += d
        runs[:n] += np.array(s["runs"], dtype=int)
    return series_from_sums(nees, dof, runs)


def _weighted(values_and_weights: list) -> Optional[float]:
    pairs = [(v, w) for v, w in values_and_weights if v is not None and w > 0]
    if not pairs:
        return None
    return float(sum(v * w for v, w in pairs) / sum(w for _, w in pairs))


def _pooled_final(results: list, robot: str) -> dict:
    finals = [(r["final"][robot], r) for r in results if robot in r["final"]]
    rmse_runs: dict = {}
    for f, _ in finals:
        rmse_runs.update(f.get("landmark_rmse_runs", {}))
    out = {
        **rmse_summary(dict(sorted(rmse_runs.items(), key=lambda kv: int(kv[0])))),
        "mean_pose_error_xy": _weighted([(f["mean_pose_error_xy"], r["runs"]) for f, r in finals]),
        **{k: int(sum(f.get(k, 0) for f, _ in finals)) for k in RUN_COUNTERS},
    }
    origins: dict = {}
    for b in sorted({b for f, _ in finals for b in f.get("mean_origin_error", {})}, key=int):
        parts = [
            f["mean_origin_error"][b] for f, _ in finals if b in f.get("mean_origin_error", {})
        ]
        origins[b] = {
            "m": _weighted([(p["m"], p["runs"]) for p in parts]),
            "rad": _weighted([(p["rad"], p["runs"]) for p in parts]),
            "runs": int(sum(p["runs"] for p in parts)),
        }
    out["mean_origin_error"] = origins
    return out


def pool_results(results: list) -> tuple[dict, dict]:
    """``(result, series)``: the result of all the runs of ``results`` (checked by
    :func:`check_poolable`) and its series as arrays (for the plot)."""
    check_poolable(results)
    results = sorted(results, key=lambda r: int(r["seed"]))
    pooled: dict = {
        "world": results[0]["world"],
        "runs": int(sum(int(r["runs"]) for r in results)),
        "rounds": results[0]["rounds"],
        "seed": int(results[0]["seed"]),
        "fusion": results[0].get("fusion", "exact"),
        "landmark_ids": _landmark_ids(results[0]),
        "overrides": next((_other_overrides(r) for r in results if "overrides" in r), None),
        **({"world_set": results[0]["world_set"]} if results[0].get("world_set") else {}),
        "wall_s": float(sum(float(r.get("wall_s", 0.0)) for r in results)),
        "pooled_from": [
            {"path": r["_path"], "seed": int(r["seed"]), "runs": int(r["runs"])} for r in results
        ],
        "checks": {
            k: int(sum(int(r["checks"].get(k, 0)) for r in results)) for k in results[0]["checks"]
        },
        "series": {},
        "summary": {},
        "final": {},
    }
    keys = sorted({k for r in results for k in r["series"]})
    # a single Monte Carlo lists the state series (sorted) before the NIS ones
    keys = [k for k in keys if not k.endswith("/nis")] + [k for k in keys if k.endswith("/nis")]
    series_all = {}
    for key in keys:
        s = _pooled_series(results, key)
        series_all[key] = s
        pooled["summary"][key] = _series_stats(s)
        if not key.endswith("/nis"):
            parts = [
                (r["summary"][key]["outside_support"], int(np.sum(r["series"][key]["runs"])))
                for r in results
                if key in r.get("summary", {}) and "outside_support" in r["summary"][key]
            ]
            pooled["summary"][key]["outside_support"] = {
                "max": float(max((p["max"] for p, _ in parts), default=0.0)),
                "fraction_over_1e-6": _weighted([(p["fraction_over_1e-6"], n) for p, n in parts])
                or 0.0,
            }
        pooled["series"][key] = series_json(s)
    robots = sorted({k for r in results for k in r["final"]}, key=lambda k: int(k[5:]))
    association: dict = {}
    for robot in robots:
        pooled["final"][robot] = _pooled_final(results, robot)
        counts = [r["final"][robot].get("association") for r in results if robot in r["final"]]
        counts = [c for c in counts if c]
        if counts:
            summed: dict = {}
            for c in counts:
                for k, v in c.items():
                    if k not in ASSOCIATION_RATES and isinstance(v, (int, float)):
                        summed[k] = summed.get(k, 0) + v
            association[int(robot[5:])] = summed
    if association:
        _finish_association(pooled, association)
    return pooled, series_all


def pool_montecarlo(
    paths: list, out: pathlib.Path, plot: bool = True, reference: Optional[tuple] = None
) -> dict:
    """Read, check and pool ``paths`` (Monte Carlo directories or consistency.json
    files) into ``out`` (consistency.json, its plot and report). Nothing is written when
    a result is refused (ValueError). ``reference``: as :func:`run_montecarlo`'s."""
    results = [read_result(p) for p in paths]
    pooled, series_all = pool_results(results)
    if reference is not None:
        add_reference(pooled, reference)
    out.mkdir(parents=True, exist_ok=True)
    wrote = write_outputs(out, pooled, series_all, plot)
    sets = ", ".join(
        f"seeds {p['seed']}-{p['seed'] + p['runs'] - 1}" for p in pooled["pooled_from"]
    )
    pooled["text"] = (
        f"pooled {len(results)} Monte Carlo results ({sets})\n" + format_result(pooled) + wrote
    )
    return pooled
