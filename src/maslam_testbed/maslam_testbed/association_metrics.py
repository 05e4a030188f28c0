"""How well each robot associated id-less detections, judged against the testbed's truth.

Pure Python. Only for worlds with ``landmark_ids: hidden`` (:mod:`maslam_testbed.faults`).
The testbed records, per robot and turn, the true source of every landmark detection it
sent (a landmark id, or 0 for a false one), keyed by ``(round, dx, dy)``: the measured
offset is what the robot echoes in its association log (its report's
``association.log``: ``[round, dx, dy, how, entry id]`` per detection, ``how`` as in
:mod:`maslam_robot.association`), and it is a float64 that no transport changes, so the
two meet without the truth ever reaching the robot.

A landmark the robot started is *labelled* with the source of the detection that
started it (0: it came from clutter). Then, over the run:

- ``precision`` = correct pairings / pairings: a pairing of a detection with a landmark
  is correct when the detection's source is that landmark's label (and not clutter);
- ``recall`` = correct pairings / possible ones: detections of a true landmark L made
  while the robot's map held a landmark labelled L (it could have paired them);
- ``created``, ``created_from_clutter``, ``duplicates`` (started for an L that already
  had a landmark), ``unused`` (detections left unpaired though compatible), ``expired``
  (tentative ones dropped), ``clutter_in_map`` (landmarks labelled 0 in the final map)
  and ``clutter_confirmed`` (of those, the confirmed ones).
"""

from __future__ import annotations

from typing import Any

from maslam_robot import entries
from maslam_robot.association import MATCHED, NEW, UNUSED


def record_truth(truth: dict, round_: int, detections, sources) -> None:
    """Add one turn's ``{(round, dx, dy): source}`` for its landmark detections."""
    for d, src in zip(detections, sources):
        if src is not None:
            truth[(int(round_), float(d.dx), float(d.dy))] = int(src)


def association_metrics(truth: dict, report: dict) -> tuple[dict, dict]:
    """``(metrics, labels)`` of one robot: ``labels`` is ``{entry id: true landmark id,
    0 for clutter}`` of every landmark it started."""
    expired_at: dict[int, list] = {}
    for e, r in report.get("expired", []):
        expired_at.setdefault(int(r), []).append(int(e))
    labels: dict[int, int] = {}
    alive: dict[int, int] = {}  # label -> number of live landmarks with it
    live: set = set()
    n: dict[str, Any] = {
        "pairings": 0,
        "correct": 0,
        "possible": 0,
        "found": 0,
        "created": 0,
        "created_from_clutter": 0,
        "duplicates": 0,
        "unused": 0,
        "unused_clutter": 0,
        "unknown": 0,
        "expired": 0,
    }

    def expire_through(round_):
        for r in sorted(k for k in expired_at if k <= round_):
            for e in expired_at.pop(r):
                if e in live:
                    live.discard(e)
                    alive[labels[e]] -= 1
                    n["expired"] += 1

    for r, dx, dy, how, e in report.get("log", []):
        expire_through(int(r) - 1)  # expiries are booked at the end of their turn
        src = truth.get((int(r), float(dx), float(dy)))
        if src is None:
            n["unknown"] += 1
            continue
        possible = src > 0 and alive.get(src, 0) > 0
        n["possible"] += int(possible)
        e = int(e)
        if how == MATCHED:
            n["pairings"] += 1
            ok = src > 0 and labels.get(e) == src
            n["correct"] += int(ok)
            n["found"] += int(ok and possible)
        elif how == NEW:
            n["created"] += 1
            n["created_from_clutter"] += int(src == 0)
            n["duplicates"] += int(possible)
            labels[e] = src
            live.add(e)
            alive[src] = alive.get(src, 0) + 1
        elif how == UNUSED:
            n["unused"] += 1
            n["unused_clutter"] += int(src == 0)
    expire_through(10**18)
    tentative = {int(e) for e in report.get("tentative", [])}
    clutter = [e for e in live if labels[e] == 0]
    n["clutter_in_map"] = len(clutter)
    n["clutter_confirmed"] = len([e for e in clutter if e not in tentative])
    n["precision"] = n["correct"] / n["pairings"] if n["pairings"] else None
    n["recall"] = n["found"] / n["possible"] if n["possible"] else None
    n["jcbb_nodes"] = int(report.get("jcbb_nodes", 0))
    n["jcbb_capped"] = int(report.get("jcbb_capped", 0))
    return n, labels


def between_robot_metrics(between: dict, labels: dict, fused_ids, fused_kinds) -> dict:
    """Matches between robots (:mod:`maslam_robot.map_matching`), judged by ``labels``
    (``{track id: true landmark id, 0 for clutter}`` of every robot's tracks).

    - ``precision`` = correct matches / matches over the run: a match of the fused
      map's entries named ``a`` and ``b`` is correct when both were started by the
      same true landmark (not clutter);
    - ``recall``, over the final fused map: every landmark entry holds its name's
      source entry and those aliased to it (``between.alias``); of the pairs of source
      entries of two different robots started by one true landmark, the fraction that
      are in one fused entry (a landmark two robots mapped and the fusion kept twice is a
      pair missed)."""
    log = between.get("log", [])
    correct = sum(
        1
        for _, a, b, _ in log
        if labels.get(int(a), 0) > 0 and labels.get(int(a)) == labels.get(int(b))
    )
    members: dict[int, list] = {}
    for e, k in zip(list(fused_ids), list(fused_kinds)):
        if int(k) == entries.LANDMARK and entries.is_track_id(int(e)):
            members[int(e)] = [int(e)]
    for s, name in between.get("alias", []):
        if int(name) in members:
            members[int(name)].append(int(s))
    by_label: dict[int, list] = {}
    for name, group in members.items():
        for s in group:
            lab = labels.get(s, 0)
            if lab > 0:
                by_label.setdefault(lab, []).append((name, track_robot(s)))
    possible = joined = 0
    for group in by_label.values():
        for u in range(len(group)):
            for v in range(u + 1, len(group)):
                if group[u][1] != group[v][1]:
                    possible += 1
                    joined += int(group[u][0] == group[v][0])
    return {
        "matches": len(log),
        "matches_correct": correct,
        "pairs_possible": possible,
        "pairs_joined": joined,
        "precision": correct / len(log) if log else None,
        "recall": joined / possible if possible else None,
    }


def track_robot(entry_id: int) -> int:
    """Which robot named a track id (:func:`maslam_robot.entries.track_id`)."""
    return (int(entry_id) - entries.TRACK_OFFSET) // entries.TRACK_BLOCK
