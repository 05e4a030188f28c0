"""Monte Carlo consistency check: M seeded in-process runs of one world.

Per round k and robot, over runs i (seed = base seed + i):

- ``pose``: NEES of the (fused) pose estimate, dim 3 (rank of P when smaller);
- ``landmarks``: NEES of the block of all landmarks the robot knows, dim 2L_k;
- ``map``: NEES of landmarks and estimated origins together, only once the robot has
  fused another robot's map (after first contact);
- ``origin<b>``: NEES of the estimated origin of robot b, dim 2;
- ``nis``: the NIS of that round's accepted detections, jointly (``nu^T S^-1 nu`` of
  the fused batch: the detections share the robot's error), normalised by 2 per detection.

Each value is the estimate given everything the robot's sensors said about that round:
a robot whose move the bump sensor reported blocked learns it at its next turn, so its
step is evaluated on a copy that has already settled the bump.

The ANEES (sum NEES / sum dof) is compared with the two-sided 95 % chi-square interval
for that many dof (:mod:`maslam_robot.consistency`). ``over`` is the fraction of rounds
at or below the upper bound: the "never over-confident" criterion.

Errors: each robot's final landmark RMSE (its fused map at the last round) is kept per
run (``landmark_rmse_runs``, by seed) with the mean over the runs and that mean's
standard error ``s / sqrt(M)``. An exploring run's path depends on its estimates, so two
worlds on the same seeds soon follow different paths: their per-run errors are treated
as two independent samples. The ratio of two mean RMSEs ``R = a / b`` (``--reference``,
:func:`rmse_ratio`) has the delta-method standard error

    se(R) = R sqrt(se(a)^2 / a^2 + se(b)^2 / b^2)

(first order in the relative errors; ``tests/test_montecarlo_reference.py`` checks it
against a bootstrap), so a target such as "within 1.2 times the reference" can be read
against the noise of M runs.
"""

from __future__ import annotations

import copy
import json
import math
import pathlib
import signal
import time
from typing import Optional, Sequence

import numpy as np

from maslam_robot import entries
from maslam_robot.consistency import anees_series

from .association_metrics import association_metrics, between_robot_metrics
from .metrics import evaluate
from .outputs import Progress
from .runner import run_in_process


REQUIRED_INSIDE = 0.9  # a series is consistent when inside the 95 % bounds this often
# final[robot] counters summed over the runs (0 in a clean run but collisions)
RUN_COUNTERS = (
    "collisions",
    "rejected",
    "fusion_refused",
    "anchors_dropped",
    "timeouts",
    "turn_failures",
)
# final[robot]["association"] fields computed from the summed counts (_finish_association)
ASSOCIATION_RATES = ("precision", "recall", "between_precision", "between_recall")
SERIES_FIELDS = ("anees", "lo", "hi", "dof", "runs")  # a series as consistency.json keeps it


def _evaluate_fused(core, M, world, rid: int, loop, labels) -> dict:
    """:func:`metrics.evaluate` of robot ``rid``'s fused map ``M`` at this point of
    ``loop``; without a compass with the poses of the frames it fused."""
    frames = None if world.compass else core.fusion.frames
    return evaluate(M, world, rid, loop.sim.pose(rid), loop.sighting_truth, labels, frames)


def _mean_origin_errors(finals: list) -> dict:
    """``{robot b: {"m", "rad", "runs"}}``: mean final error of b's estimated origin over
    the runs that learned it (``rad``: its frame's rotation, without a compass)."""
    out = {}
    for b in sorted({b for f in finals for b in f["origins"]}, key=int):
        errs = [f["origins"][b] for f in finals if b in f["origins"]]
        rad = [e[1] for e in errs if e[1] is not None]
        out[b] = {
            "m": float(np.mean([e[0] for e in errs])),
            "rad": float(np.mean(rad)) if rad else None,
            "runs": len(errs),
        }
    return out


def mean_and_se(values) -> tuple:
    """Mean of ``values`` and its standard error ``s / sqrt(n)`` (``s`` with ``n - 1``);
    the error is nan for fewer than two values, both nan for none."""
    v = np.asarray([float(x) for x in values], dtype=float)
    if not v.size:
        return math.nan, math.nan
    se = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
    return float(np.mean(v)), se


def rmse_ratio(runs, reference_runs) -> dict:
    """The ratio of two mean RMSEs (per-run values; None entries skipped) and its
    delta-method standard error (module docstring), two independent samples."""
    a = [float(x) for x in runs if x is not None]
    b = [float(x) for x in reference_runs if x is not None]
    mean_a, se_a = mean_and_se(a)
    mean_b, se_b = mean_and_se(b)
    if not (a and b) or mean_b <= 0.0:
        return {"ratio": None, "se": None, "runs": len(a), "reference_runs": len(b)}
    ratio = mean_a / mean_b
    se = ratio * math.sqrt((se_a / mean_a) ** 2 + (se_b / mean_b) ** 2) if mean_a > 0 else 0.0
    return {
        "ratio": ratio,
        "se": None if math.isnan(se) else se,
        "mean": mean_a,
        "reference_mean": mean_b,
        "runs": len(a),
        "reference_runs": len(b),
    }


def add_reference(result: dict, reference: tuple) -> None:
    """``result["reference"]``: each robot's mean RMSE as a ratio to the reference's
    (``(label, per-robot per-run RMSEs)``, :func:`read_reference`)."""
    label, per_robot = reference
    result["reference"] = {"from": str(label), "robots": {}}
    for key, f in result["final"].items():
        if key in per_robot:
            result["reference"]["robots"][key] = rmse_ratio(
                f["landmark_rmse_runs"].values(), per_robot[key]
            )


def read_consistency(path, label: str = "") -> tuple:
    """``(file, its JSON)``: a Monte Carlo's consistency.json, given its directory or the
    file. ValueError ``"<label><file>: cannot read ..."`` when missing or unreadable."""
    path = pathlib.Path(path)
    if path.is_dir():
        path = path / "consistency.json"
    try:
        return path, json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{label}{path}: cannot read a consistency.json ({exc})") from None


def read_reference(path) -> dict:
    """Per-robot per-run RMSEs of an earlier Monte Carlo (its directory or its
    consistency.json): ``{"robot1": [rmse or None, ...], ...}``. ValueError (with the
    reason) if the file is missing, unreadable or has no per-run errors."""
    path, data = read_consistency(path, "--reference ")
    final = data.get("final") if isinstance(data, dict) else None
    if not isinstance(final, dict) or not final:
        raise ValueError(f"--reference {path}: no per-robot results ('final')")
    out = {}
    for robot, f in final.items():
        runs = f.get("landmark_rmse_runs") if isinstance(f, dict) else None
        if not isinstance(runs, dict):
            raise ValueError(
                f"--reference {path}: {robot} has no per-run errors (landmark_rmse_runs): "
                "written before they were kept; run that Monte Carlo again"
            )
        out[robot] = list(runs.values())
    return out


def _series_stats(series: dict) -> dict:
    valid = series["dof"] > 0
    below_hi = valid & (series["anees"] <= series["hi"])
    above = valid & (series["anees"] > series["hi"])
    below = valid & (series["anees"] < series["lo"])
    n_valid = int(np.count_nonzero(valid))
    frac = (lambda m: float(np.count_nonzero(m) / n_valid)) if n_valid else (lambda m: math.nan)
    inside = series["fraction_inside"]
    if not n_valid:
        verdict = "no data"
    elif inside >= REQUIRED_INSIDE:
        verdict = "consistent"
    elif frac(above) >= frac(below):
        verdict = "over-confident"
    else:
        verdict = "under-confident"
    return {
        "steps": n_valid,
        "fraction_inside": inside,
        "fraction_not_over": frac(below_hi),
        "fraction_above": frac(above),
        "fraction_below": frac(below),
        "mean_anees": float(np.nanmean(series["anees"])) if n_valid else float("nan"),
        "median_bounds": [float(np.nanmedian(series["lo"])), float(np.nanmedian(series["hi"]))]
        if n_valid
        else [math.nan, math.nan],
        "verdict": verdict,
    }


def overrides_besides_fusion(overrides: dict | None) -> dict:
    """The parameters a Monte Carlo's runs were given besides ``fusion``, which its
    result keeps under a key of its own (what consistency.json records as ``overrides``,
    and what :mod:`mc_pool` compares)."""
    return {k: v for k, v in (overrides or {}).items() if k != "fusion"}


def _one_run(world, run_seed: int, rounds: int, overrides: dict | None) -> dict:
    """One seeded in-process run: its NEES series (``per_run``), NIS (``nis``), final
    errors and counters (``final``), association counts (``association``, hidden ids)
    and covariance checks (``checks``), all per robot; picklable, for a worker."""
    robot_ids = [spec.id for spec in world.robots]
    hidden = world.landmark_ids == "hidden"
    checks = {"steps": 0, "nonfinite": 0, "asymmetric": 0, "not_psd": 0}
    per_run: dict[str, list] = {}
    nis_run: dict[int, list] = {rid: [] for rid in robot_ids}
    labels: Optional[dict] = {} if hidden else None  # hidden ids: track -> true landmark
    seen_log = {rid: 0 for rid in robot_ids}

    def on_round(r, loop, cores):
        _label_new_tracks(labels, seen_log, loop, cores)
        for rid, core in cores.items():
            if loop.bumped.get(rid, False):
                # The bump sensor's report of this round reaches the robot with its
                # next turn; the estimate of this step is the one given that report.
                core = copy.deepcopy(core)
                core.end_of_run(previous_bumped=True)
            P = core.ekf.P
            checks["steps"] += 1
            if not (np.all(np.isfinite(P)) and np.all(np.isfinite(core.ekf.x))):
                checks["nonfinite"] += 1
                continue
            scale = max(1.0, float(np.max(np.abs(P))))
            if np.max(np.abs(P - P.T)) > 1e-9 * scale:
                checks["asymmetric"] += 1
            try:
                np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
            except np.linalg.LinAlgError:
                checks["not_psd"] += 1
            M = core.fused_map()
            ev = _evaluate_fused(core, M, world, rid, loop, labels)
            nees = ev["nees"]
            per_run.setdefault(f"robot{rid}/pose", []).append(
                (nees["pose"], nees["pose_dof"], nees["pose_outside_support"])
            )
            per_run.setdefault(f"robot{rid}/landmarks", []).append(
                (nees["landmarks"], nees["landmarks_dof"], nees["landmarks_outside_support"])
                if nees["landmarks"] is not None
                else None
            )
            contact = any(
                k == entries.ORIGIN and e != entries.origin_id(rid)
                for e, k in zip(M.ids.tolist(), M.kinds.tolist())
            )
            per_run.setdefault(f"robot{rid}/map", []).append(
                (nees["map"], nees["map_dof"], nees["map_outside_support"])
                if contact and nees["map"] is not None
                else None
            )
            for o in ev["origins"]:
                key = f"robot{rid}/origin{o['of']}"
                per_run.setdefault(key, [None] * r)
                per_run[key].append((o["nees"], o["nees_dof"], o["outside_support"]))
            for key, lst in per_run.items():  # keep every series aligned with rounds
                if key.startswith(f"robot{rid}/") and len(lst) < r + 1:
                    lst.append(None)
            nis_run[rid].append(core.last_nis_batch)

    loop, cores = run_in_process(
        world, run_seed, rounds, overrides, on_round=on_round, track_coverage=False
    )
    _label_new_tracks(labels, seen_log, loop, cores)
    association: dict[int, dict] = {rid: {} for rid in robot_ids}
    if hidden:
        _add_association_counts(association, loop, cores, labels)
    final = {}
    for rid, core in cores.items():
        ev = _evaluate_fused(core, core.fused_map(), world, rid, loop, labels)
        final[rid] = {
            "landmark_rmse": ev["landmark_rmse"],
            "pose_xy": ev["pose_error"]["xy"],
            # m, and rad without a compass (the estimated frame's rotation)
            "origins": {str(o["of"]): [o["error"], o.get("heading_error")] for o in ev["origins"]},
            "collisions": int(loop.sim.collisions.get(rid, 0)),
            "rejected": int(core.stats.rejected),
            "fusion_refused": int(core.fusion_check.count()),
            "anchors_dropped": int(core.fusion_check.dropped_count()),
            "timeouts": int(core.stats.timeouts),
            "turn_failures": int(loop.turn_failures.get(rid, 0)),
        }
    return {
        "per_run": per_run,
        "nis": nis_run,
        "final": final,
        "association": association,
        "checks": checks,
    }


_WORKER_ARGS: tuple = ()  # (world, rounds, overrides) in a forked worker


def _worker_init() -> None:
    # The pool ends its idle workers with SIGTERM: the default action, not the CLI's
    # handler (which turns it into a KeyboardInterrupt and a traceback per worker).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def _worker_run(run_seed: int) -> dict:
    world, rounds, overrides = _WORKER_ARGS
    return _one_run(world, run_seed, rounds, overrides)


def _runs(world, seeds: list, rounds: int, overrides, jobs: int):
    """The runs' results in seed order; ``jobs`` > 1: that many forked workers (each run
    is independent and seeded, so the result does not depend on ``jobs``)."""
    if jobs <= 1 or len(seeds) <= 1:
        for s in seeds:
            yield _one_run(world, s, rounds, overrides)
        return
    import multiprocessing

    global _WORKER_ARGS
    _WORKER_ARGS = (world, rounds, overrides)
    try:
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(min(jobs, len(seeds)), initializer=_worker_init) as pool:
            yield from pool.imap(_worker_run, seeds)
            pool.close()
            pool.join()
    finally:
        _WORKER_ARGS = ()


def run_montecarlo(
    world,
    runs: int,
    rounds: int,
    seed: int,
    out: pathlib.Path,
    overrides: dict | None = None,
    progress: bool = True,
    plot: bool = True,
    jobs: int = 1,
    reference: Optional[tuple] = None,
    world_set: Sequence[str] = (),
) -> dict:
    """``reference``: ``(label, per-robot per-run RMSEs)`` of an earlier Monte Carlo
    (:func:`read_reference`): each robot's mean RMSE is compared with it
    (:func:`rmse_ratio`, ``result["reference"]``). ``world_set``: the ``--set`` settings
    the world was changed by (:func:`maslam_testbed.world_settings.normalised`), kept in
    the result (``world_set``, only when there are some) for :mod:`mc_pool` to compare."""
    out.mkdir(parents=True, exist_ok=True)
    robot_ids = [spec.id for spec in world.robots]
    # records[name][run] = list over rounds of (nees, dof) or None
    records: dict = {}
    nis_records: dict = {rid: [] for rid in robot_ids}
    checks = {"steps": 0, "nonfinite": 0, "asymmetric": 0, "not_psd": 0}
    final_errors: dict[int, list[dict]] = {rid: [] for rid in robot_ids}
    hidden = world.landmark_ids == "hidden"
    association: dict[int, dict] = {rid: {} for rid in robot_ids}  # counts summed over runs
    bar = Progress(runs, enabled=progress, label="runs")
    t0 = time.monotonic()

    seeds = [seed + i for i in range(runs)]
    for i, one in enumerate(_runs(world, seeds, rounds, overrides, jobs)):
        for k, v in one["checks"].items():
            checks[k] += v
        for rid in robot_ids:
            final_errors[rid].append(one["final"][rid])
            nis_records[rid].append(one["nis"][rid])
            for key, v in one["association"][rid].items():
                association[rid][key] = association[rid].get(key, 0) + v
        for key, lst in one["per_run"].items():
            records.setdefault(key, []).append(lst)
        bar(i + 1, runs)
    bar.close()

    result = {
        "world": world.name,
        "runs": runs,
        "rounds": rounds,
        "seed": seed,
        "fusion": (overrides or {}).get("fusion", "exact"),
        "landmark_ids": world.landmark_ids,  # "known" too with --oracle-ids
        "overrides": overrides_besides_fusion(overrides),
        **({"world_set": list(world_set)} if world_set else {}),
        "wall_s": time.monotonic() - t0,
        "checks": checks,
        "series": {},
        "summary": {},
        "final": {},
    }
    series_all = {}
    for key, per3 in sorted(records.items()):
        per = [[None if t is None else (t[0], t[1]) for t in run] for run in per3]
        outside = [t[2] for run in per3 for t in run if t is not None]
        s = anees_series(per)
        series_all[key] = s
        result["summary"][key] = _series_stats(s)
        # error in directions the filter claims to know exactly (m, rad; 0 when none)
        result["summary"][key]["outside_support"] = {
            "max": float(max(outside, default=0.0)),
            "fraction_over_1e-6": float(np.mean(np.array(outside) > 1e-6)) if outside else 0.0,
        }
        result["series"][key] = series_json(s)
    for rid in robot_ids:
        s = anees_series(nis_records[rid])
        series_all[f"robot{rid}/nis"] = s
        result["summary"][f"robot{rid}/nis"] = _series_stats(s)
        result["series"][f"robot{rid}/nis"] = series_json(s)
        result["final"][f"robot{rid}"] = {
            **rmse_summary({str(s): e["landmark_rmse"] for s, e in zip(seeds, final_errors[rid])}),
            "mean_pose_error_xy": float(np.mean([e["pose_xy"] for e in final_errors[rid]])),
            **{k: int(sum(e[k] for e in final_errors[rid])) for k in RUN_COUNTERS},
            "mean_origin_error": _mean_origin_errors(final_errors[rid]),
        }
    if hidden:
        _finish_association(result, association)
    if reference is not None:
        add_reference(result, reference)
    result["text"] = format_result(result) + write_outputs(out, result, series_all, plot)
    return result


def series_json(series: dict) -> dict:
    """A series of :func:`anees_series` as consistency.json keeps it."""
    return {k: _jsonable(series[k]) for k in SERIES_FIELDS}


def rmse_summary(rmse_runs: dict) -> dict:
    """final[robot]'s RMSE fields from the per-run RMSEs ``{seed: rmse or None}``: their
    mean and its standard error over the runs that have one, and the runs themselves."""
    rmse = [v for v in rmse_runs.values() if v is not None]
    mean, se = mean_and_se(rmse)
    return {
        "mean_landmark_rmse": mean if rmse else None,
        "landmark_rmse_se": None if math.isnan(se) else se,
        "landmark_rmse_runs": rmse_runs,
    }


def write_outputs(out: pathlib.Path, result: dict, series_all: dict, plot: bool) -> str:
    """consistency.json, consistency.png (``plot``) and report.html of ``result`` in
    ``out``; the line that says so."""
    (out / "consistency.json").write_text(json.dumps(result, indent=1))
    if plot:
        plot_consistency(out / "consistency.png", series_all, result)
    from .report import write_report

    report = write_report(out, kind="montecarlo")
    return (
        f"\nwrote {out / 'consistency.json'}"
        + (f", {out / 'consistency.png'}" if plot else "")
        + f" and {report}"
    )


def _add_association_counts(association: dict, loop, cores, labels) -> None:
    """Hidden ids: add one run's association counts of every robot to ``association``
    (those between robots as ``between_<count>``)."""
    for rid, core in cores.items():
        report = core.report()["association"]
        counts, _ = association_metrics(loop.detection_truth.get(rid, {}), report)
        if "between" in report:
            F = core.fused_map()
            between = between_robot_metrics(report["between"], labels or {}, F.ids, F.kinds)
            counts.update({f"between_{k}": v for k, v in between.items()})
        for key, v in counts.items():
            if isinstance(v, int):
                association[rid][key] = association[rid].get(key, 0) + v


def _finish_association(result: dict, association: dict) -> None:
    """Precision and recall of the counts summed over the runs, into ``result``."""
    for rid, a in association.items():
        a["precision"] = a["correct"] / a["pairings"] if a.get("pairings") else None
        a["recall"] = a["found"] / a["possible"] if a.get("possible") else None
        if "between_matches" in a:
            m, p = a["between_matches"], a["between_pairs_possible"]
            a["between_precision"] = a["between_matches_correct"] / m if m else None
            a["between_recall"] = a["between_pairs_joined"] / p if p else None
        result["final"][f"robot{rid}"]["association"] = a


def _label_new_tracks(labels: Optional[dict], seen_log: dict, loop, cores) -> None:
    """Hidden ids: label the landmarks the robots started since the last call with the
    true source of the detection that started each (:mod:`association_metrics`)."""
    from maslam_robot.association import NEW

    if labels is None:  # the oracle's ids
        return
    for rid, core in cores.items():
        log = core.association_log
        truth = loop.detection_truth.get(rid, {})
        for r, dx, dy, how, e in log[seen_log[rid] :]:
            if how == NEW:
                labels[int(e)] = truth.get((int(r), float(dx), float(dy)), 0)
        seen_log[rid] = len(log)


def _jsonable(a):
    return [
        None if (isinstance(v, float) and math.isnan(v)) else v for v in np.asarray(a).tolist()
    ]


def format_result(result: dict) -> str:
    lines = [
        f"{result['world']}: {result['runs']} runs x {result['rounds']} rounds, "
        f"fusion {result['fusion']}, {result['wall_s']:.1f} s"
        + "".join(f", --set {s}" for s in result.get("world_set", ())),
        f"{'series':<24} {'steps':>5} {'inside 95%':>10} {'<= upper':>9} {'mean ANEES':>10}",
    ]
    for key, s in result["summary"].items():
        lines.append(
            f"{key:<24} {s['steps']:>5} {s['fraction_inside']:>10.3f} "
            f"{s['fraction_not_over']:>9.3f} {s['mean_anees']:>10.3f}"
        )
    lines.append("")
    for key, f in result["final"].items():
        a = f.get("association")
        if a:
            lines.append(
                f"{key}: association precision {_pct(a['precision'])}, recall "
                f"{_pct(a['recall'])} ({a['pairings']} pairings, {a['possible']} possible), "
                f"{a['created_from_clutter']} landmarks started from clutter, "
                f"{a['clutter_confirmed']} of them confirmed"
            )
            if "between_matches" in a:
                lines.append(
                    f"{key}: between robots precision {_pct(a['between_precision'])} "
                    f"({a['between_matches']} matches), recall {_pct(a['between_recall'])} "
                    f"({a['between_pairs_joined']} of {a['between_pairs_possible']} pairs "
                    "of two robots' entries of one landmark joined in the final maps)"
                )
    ref = result.get("reference", {"robots": {}})
    for key, f in result["final"].items():
        if f.get("mean_landmark_rmse") is None:
            continue
        se = f.get("landmark_rmse_se")
        line = f"{key}: final landmark RMSE {f['mean_landmark_rmse']:.4f} m" + (
            f" +- {se:.4f} (standard error of the mean)" if se is not None else ""
        )
        r = ref["robots"].get(key)
        if r is not None and r["ratio"] is not None:
            line += (
                f", {r['ratio']:.2f}"
                + (f" +- {r['se']:.2f}" if r["se"] is not None else "")
                + f" x the reference's {r['reference_mean']:.4f} m ({r['reference_runs']} runs"
                f" of {ref['from']})"
            )
        lines.append(line)
    for key, s in result["summary"].items():
        if not s["steps"]:
            continue
        lo, hi = s["median_bounds"]
        out = s.get("outside_support", {}).get("max", 0.0)
        lines.append(
            f"{key}: {s['verdict'].upper()}: inside the 95 % bounds on "
            f"{100 * s['fraction_inside']:.1f} % of {s['steps']} steps (needs "
            f"{100 * REQUIRED_INSIDE:.0f} %), above {100 * s['fraction_above']:.1f} %, below "
            f"{100 * s['fraction_below']:.1f} %; mean ANEES {s['mean_anees']:.2f}, bounds "
            f"~[{lo:.2f}, {hi:.2f}]"
            + (f"; error outside the support up to {out:.2g}" if out > 1e-9 else "")
        )
    c = result["checks"]
    lines.append(
        f"covariance checks over {c['steps']} robot-steps: non-finite {c['nonfinite']}, "
        f"asymmetric {c['asymmetric']}, not PSD {c['not_psd']}"
    )
    return "\n".join(lines)


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.2f} %"


def plot_consistency(path, series_all: dict, result: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(series_all)
    fig, axes = plt.subplots(
        len(keys), 1, figsize=(9, 2.0 * len(keys) + 0.5), sharex=True, squeeze=False
    )
    for ax, key in zip(axes[:, 0], keys):
        s = series_all[key]
        k = np.arange(len(s["anees"]))
        ax.fill_between(k, s["lo"], s["hi"], color="0.85", label="95% bounds")
        ax.plot(
            k, s["anees"], lw=0.8, label="ANEES / dim" if not key.endswith("nis") else "ANIS / dim"
        )
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_ylabel(key, fontsize=7)
        ax.set_ylim(
            0, max(3.0, float(np.nanmax(s["hi"])) * 1.2 if np.any(np.isfinite(s["hi"])) else 3.0)
        )
        ax.legend(fontsize=6, loc="upper right")
    axes[-1, 0].set_xlabel("round")
    fig.suptitle(
        f"{result['world']}: {result['runs']} runs, fusion {result['fusion']}", fontsize=9
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
