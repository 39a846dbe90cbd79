"""The Foxglove layout shipped with the package (``viewing/foxglove_layout.json``).

Built with ``foxglove.layouts`` (the SDK's typed layout model) over the channels of
``world.foxglove_channels``; regenerate with ``python -m viewing.layout`` (a test
checks the shipped file is what this builds). Panels:

    left    3D panel, top-down (orthographic, looking down z) on the fixed frame ``world``:
            /scene (robots, trails, edges, the obstacles ``obstacle/<k>``) and /poses,
            transforms hidden; /scene is shown whole, in the entities' own colours (no
            entity filter, no colour override), so a scenario's obstacles need no setting
    right   plot of the formation error and the min pair distance (/metrics);
            plot of the pair distances r_mn against δ_mn (Figs. 5, 7: the first
            ``PAIRS`` pairs, i.e. every pair of a pentagon); log panel on /events;
            one state table per robot (/robot_<i>/state, the first ``ROBOTS``)
"""

from __future__ import annotations

import json
import sys
from itertools import combinations
from pathlib import Path

from world.foxglove_channels import FRAME, TOPIC_EVENTS, TOPIC_METRICS, TOPIC_POSES, TOPIC_SCENE, state_topic

LAYOUT_FILE = Path(__file__).resolve().parent / "foxglove_layout.json"
ROBOTS = 5
PAIRS = ROBOTS * (ROBOTS - 1) // 2
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf")


def build() -> dict:
    """The layout as a JSON-ready dict."""
    import foxglove.layouts as fl

    scene = fl.ThreeDeePanel(title="world (top-down)", config=fl.ThreeDeeConfig(
        fixed_frame=FRAME, follow_tf=FRAME, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=60.0, phi=0.0, theta_offset=0.0,
                                            target=(0.0, 0.0, 0.0)),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(visible=False)),
        topics={TOPIC_SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                TOPIC_POSES: fl.BaseRendererPosesTopicSettings(visible=False)}))
    error = fl.PlotPanel(title="formation error and min distance", config=fl.PlotConfig(
        show_legend=True, y_axis_label="m",
        paths=[fl.PlotSeries(value=f"{TOPIC_METRICS}.formation_error", label="formation error E", color="#d62728"),
               fl.PlotSeries(value=f"{TOPIC_METRICS}.min_distance", label="min pair distance", color="#1f77b4")]))
    pairs = []
    for k, (m, n) in enumerate(combinations(range(ROBOTS), 2)):
        colour = COLOURS[k % len(COLOURS)]
        pairs += [fl.PlotSeries(value=f"{TOPIC_METRICS}.pairs[{k}].r", label=f"r {m}-{n}", color=colour),
                  fl.PlotSeries(value=f"{TOPIC_METRICS}.pairs[{k}].delta", label=f"δ {m}-{n}", color=colour,
                                line_style="dashed", line_size=1.0)]
    distances = fl.PlotPanel(title="pair distances r_mn and δ_mn", config=fl.PlotConfig(
        show_legend=False, y_axis_label="m", paths=pairs))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=TOPIC_EVENTS))
    tables = fl.TabContainer(tabs=[fl.TabItem(title=f"robot {i}", content=fl.TablePanel(
        title=f"robot {i}", config=fl.TableConfig(topic_path=state_topic(i)))) for i in range(ROBOTS)])
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=error), fl.SplitItem(proportion=1, content=distances),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=events), fl.SplitItem(proportion=1, content=tables)]))])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=right)]))
    return json.loads(layout.to_json())


def text() -> str:
    return json.dumps(build(), indent=2, ensure_ascii=False) + "\n"


def main() -> int:
    LAYOUT_FILE.write_text(text(), encoding="utf-8")
    print(LAYOUT_FILE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
