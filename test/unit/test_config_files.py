"""Configuration values stand in one place: ``config/nodes.yaml`` repeats no schema default.

The nodes' parameters and their defaults are declared once, in ``config/params/<node>.yaml``;
``config/nodes.yaml`` (the launch file's and ``origami-bringup``'s ``--params-file``) lists only
what differs from them, so a default changed in the schema is not silently kept at its old value.
Likewise the settings classes take their defaults from their config file, not from a copy.
"""
from pathlib import Path

import pytest
import yaml

from origami_ros.envs.collision import ArmGeometry
from origami_ros.guard.settings import CorrectorSettings, ShieldSettings
from origami_ros.locate import config_defaults
from origami_ros.model import params as mp
from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.nodes import NODES, params_by_node

ROOT = Path(__file__).resolve().parents[2]


def repeated_defaults(cfg: dict) -> list[str]:
    """``node.param = value`` of every entry of a params file equal to its schema default."""
    out = []
    for node, values in params_by_node(cfg).items():
        defs = load_schema(node).defs
        for name, value in values.items():
            assert name in defs, f'{node}: {name} is not a parameter of {node}'
            if value == defs[name].default:
                out.append(f'{node}.{name} = {value!r}')
    return out


def test_nodes_yaml_lists_only_what_differs_from_the_defaults():
    cfg = yaml.safe_load((ROOT / 'config' / 'nodes.yaml').read_text())
    assert not repeated_defaults(cfg), repeated_defaults(cfg)


def test_the_check_sees_a_repeat():
    node = NODES[0]
    name, d = next(iter(load_schema(node).defs.items()))
    assert repeated_defaults({f'/**/{node}': {'ros__parameters': {name: d.default}}}) == \
        [f'{node}.{name} = {d.default!r}']


def test_model_parameters_come_from_the_file_only(monkeypatch):
    """``ModelParams`` has no code defaults: a key ``config/model.yaml`` lacks is named."""
    full = yaml.safe_load((ROOT / 'config' / 'model.yaml').read_text())
    assert mp.ModelParams.from_config().kappa == full['kappa']
    monkeypatch.setattr(mp, 'load_config', lambda name: {k: v for k, v in full.items()
                                                         if k != 'kappa'})
    with pytest.raises(ValueError, match='missing keys.*kappa'):
        mp.ModelParams.from_config()
    monkeypatch.setattr(mp, 'load_config', lambda name: {**full, 'solver': {'max_iter': 5}})
    with pytest.raises(ValueError, match='solver must set exactly'):
        mp.ModelParams.from_config()


def test_settings_defaults_are_the_files():
    """``ShieldSettings()``, ``CorrectorSettings()``, ``ArmGeometry()``: the files' values."""
    shipped = yaml.safe_load((ROOT / 'config' / 'safety_shield.yaml').read_text())
    assert ShieldSettings().margin_mm == shipped['shield']['margin_mm']
    assert ShieldSettings().scales == tuple(shipped['shield']['scales'])
    assert CorrectorSettings().radius_mm == shipped['corrector']['radius_mm']
    model = yaml.safe_load((ROOT / 'config' / 'model.yaml').read_text())
    assert ArmGeometry().outline_margin == model['outline_margin']
    with pytest.raises(ValueError, match=r'safety_shield.yaml shield: no radius_mm'):
        @config_defaults('safety_shield', 'shield')
        class _Wrong:
            margin_mm: float
            radius_mm: float
