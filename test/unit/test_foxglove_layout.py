"""The shipped Foxglove layout is the generator's output and names only served channels."""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import yaml

from origami_ros.nodes.live_view import PLOT_SCHEMAS

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / 'tools'))

import foxglove_layout  # noqa: E402  (tools/ is not a package)

SERVED = {'/' + name for name in ('viz/scene', 'viz/tf', *PLOT_SCHEMAS)}


def test_shipped_layout_is_up_to_date():
    assert (ROOT / 'config' / 'foxglove_layout.json').read_text() == foxglove_layout.layout_json()


def test_layout_has_the_panels_and_only_served_channels():
    text = (ROOT / 'config' / 'foxglove_layout.json').read_text()
    layout = json.loads(text)
    assert layout['version'] == 1
    types = re.findall(r'"panelType": "(\w+)"', text)
    assert types.count('ThreeDee') == 1 and types.count('Plot') == 9 and 'RawMessages' in types
    assert [t['title'] for t in layout['content']['items'][1]['content']['tabs']] == \
        ['live', 'recording']
    topics = set(re.findall(r'"(/viz/\w+)', text))
    assert topics and topics <= SERVED, topics - SERVED
    assert {'/viz/scene', '/viz/tip_goal', '/viz/tendons', '/viz/vsj',
            '/viz/planner_status'} <= topics
    # the recording tab plots what the recorder records by default
    rec = yaml.safe_load((ROOT / 'config' / 'params' / 'episode_recorder.yaml').read_text())
    recorded = {'/' + t for t in rec['episode_recorder']['topics']['default_value']}
    plotted = set(re.findall(r'"value": "(/\w+)\.', text)) - SERVED
    assert plotted and plotted <= recorded, plotted - recorded
