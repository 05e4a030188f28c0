#!/usr/bin/env python3
"""config/foxglove_layout.json, built with foxglove-sdk's layout types (foxglove.layouts).

    python tools/foxglove_layout.py            # (re)write config/foxglove_layout.json
    python tools/foxglove_layout.py --check    # exit 1 if the file is not what this builds

Four panels: robot 1's view (3D, fixed frame robot1/map: every robot's map, ellipses and
pose, robot 1's coverage grid, the estimated TF tree), the truth (3D, fixed frame world:
true landmarks and poses, the true coverage), the TF tree, and robot 1's pose as raw
messages. The topic names are the live view's and the recording's (README graph table),
the same in both run modes, so one layout serves ``--live`` (DDS or in-process) and
run.mcap. ``tests/test_live.py`` checks that every topic it names is served.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

TOP = pathlib.Path(__file__).resolve().parent.parent
LAYOUT = TOP / "config" / "foxglove_layout.json"
ROBOTS = (1, 2, 3)  # the demo's; a world with fewer just leaves topics unused


def robot_view_topics() -> list:
    return (
        [f"/robot{r}/map_markers" for r in ROBOTS]
        + [f"/robot{r}/pose" for r in ROBOTS]
        + ["/robot1/coverage"]
    )


def truth_topics() -> list:
    return ["/testbed/ground_truth", "/testbed/coverage"]


def build() -> str:
    import foxglove.layouts as fl

    def topics(names):
        out = {}
        for t in names:
            if t.endswith("/coverage"):
                out[t] = fl.BaseRendererRosOccupancyGridTopicSettings(
                    visible=True, color_mode="map", alpha=0.6
                )
            elif t.endswith("/pose"):
                out[t] = fl.BaseRendererPoseTopicSettings(
                    visible=True, type="arrow", show_covariance=True
                )
            else:
                out[t] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        return out

    robot_view = fl.ThreeDeePanel(
        title="robot 1's view (robot1/map)",
        config=fl.ThreeDeeConfig(
            follow_tf="robot1/map", fixed_frame="robot1/map", topics=topics(robot_view_topics())
        ),
    )
    truth = fl.ThreeDeePanel(
        title="truth (world)",
        config=fl.ThreeDeeConfig(
            follow_tf="world", fixed_frame="world", topics=topics(truth_topics())
        ),
    )
    layout = fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[
                fl.SplitItem(
                    proportion=3,
                    content=fl.SplitContainer(
                        direction="row",
                        items=[fl.SplitItem(content=robot_view), fl.SplitItem(content=truth)],
                    ),
                ),
                fl.SplitItem(
                    proportion=1,
                    content=fl.SplitContainer(
                        direction="row",
                        items=[
                            fl.SplitItem(content=fl.TransformTreePanel()),
                            fl.SplitItem(
                                content=fl.RawMessagesPanel(
                                    title="robot 1 pose",
                                    config=fl.RawMessagesConfig(topic_path="/robot1/pose"),
                                )
                            ),
                        ],
                    ),
                ),
            ],
        )
    )
    return json.dumps(json.loads(layout.to_json()), indent=2, sort_keys=True) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    text = build()
    if args.check:
        ok = LAYOUT.exists() and LAYOUT.read_text() == text
        print(f"{LAYOUT}: {'up to date' if ok else 'differs from tools/foxglove_layout.py'}")
        return 0 if ok else 1
    LAYOUT.write_text(text)
    print(f"wrote {LAYOUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
