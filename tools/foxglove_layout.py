"""Write ``config/foxglove_layout.json``, the Foxglove layout of the live view and replays.

Made with the Foxglove SDK's layout API (``foxglove.layouts``), from the channel names
``origami_ros.nodes.live_view`` serves:

* left: a 3-D panel with ``/viz/scene`` (the arm, chords coloured by VSJ stiffness or
  temperature, obstacles, goal, tip trail) and ``/viz/tf``, following ``base_link``;
* right, tab *live* (the live view's channels), top to bottom: tip-to-goal distance (mm); tendon
  displacement (mm) and tension; VSJ temperature (°C) and stiffness (one series per VSJ); the
  planner's status (raw message);
* right, tab *recording* (the recorded ROS topics of an episode file): tendon displacement (m,
  ``/joint_states``), tip position (m), VSJ temperature and stiffness, the planner's status.

``test/test_foxglove_layout.py`` checks the shipped file is what this script writes and that it
names only channels the node serves. Run ``python tools/foxglove_layout.py`` after changing a
channel.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'config' / 'foxglove_layout.json'


def _plot(title: str, series: list[tuple[str, str]], by_index: bool = False) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=v, label=label, array_expansion='byIndex' if by_index else None)
        for v, label in series]))


def build() -> fl.Layout:
    """The layout.

    Returns:
        The ``foxglove.layouts.Layout``.
    """
    three_d = fl.ThreeDeePanel(title='arm', config=fl.ThreeDeeConfig(
        follow_tf='base_link', follow_mode='follow-pose',
        topics={'/viz/scene': fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(distance=0.6, perspective=True, phi=60.0,
                                            target=(0.0, 0.0, 0.1))))
    plots = [
        _plot('tip to goal (mm)', [('/viz/tip_goal.distance_mm', 'distance')]),
        _plot('tendon displacement (mm)',
              [(f'/viz/tendons.displacement_mm[{k}]', f'tendon {k + 1}') for k in range(3)]),
        _plot('tendon tension',
              [(f'/viz/tendons.tension[{k}]', f'tendon {k + 1}') for k in range(3)]),
        _plot('VSJ temperature (°C)', [('/viz/vsj.temperature_c', 'VSJ')], by_index=True),
        _plot('VSJ stiffness', [('/viz/vsj.stiffness', 'VSJ')], by_index=True),
        fl.RawMessagesPanel(title='planner status', config=fl.RawMessagesConfig(
            topic_path='/viz/planner_status', expansion='all')),
    ]
    recorded = [
        _plot('tendon displacement (m)',
              [(f'/joint_states.position[{k}]', f'tendon {k + 1}') for k in range(3)]),
        _plot('tip position (m)', [(f'/tip_pose.pose.position.{a}', a) for a in 'xyz']),
        _plot('VSJ temperature (°C)', [('/vsj_temperature.data', 'VSJ')], by_index=True),
        _plot('VSJ stiffness', [('/vsj_stiffness.data', 'VSJ')], by_index=True),
        fl.RawMessagesPanel(title='planner status', config=fl.RawMessagesConfig(
            topic_path='/goal_status.data')),
    ]
    right = fl.TabContainer(selected_tab_index=0, tabs=[
        fl.TabItem(title=title, content=fl.SplitContainer(
            direction='column', items=[fl.SplitItem(content=p) for p in panels]))
        for title, panels in (('live', plots), ('recording', recorded))])
    return fl.Layout(content=fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=right)]))


def layout_json() -> str:
    """The layout as the JSON text shipped in ``config/``.

    Returns:
        Indented JSON (stable key order) with a trailing newline.
    """
    return json.dumps(json.loads(build().to_json()), indent=2, ensure_ascii=False) + '\n'


def main() -> int:
    """Write :data:`OUT`.

    Returns:
        0.
    """
    OUT.write_text(layout_json())
    print(f'wrote {OUT}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
