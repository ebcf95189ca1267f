"""The nodes that take ``arm_config`` use the whole arm file as their model (issue 21).

``stiffness_scheduler`` heats on the file's curve and scales; ``policy_node`` plans and guards on
the file's model (kappa, force limit, the joints' reachable designs), sees the file's stiffness
of the measured temperatures, and sends its commands as ``D - tendon_offset_mm`` (so that the
arm of that file pulls ``D``). Checked against the arm file's own physics (``ArmFile.stiffness``,
``ArmFile.pulled_mm``: what ``sim_node`` runs), in one process without spinning.
"""
from __future__ import annotations

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.locate import default_checkpoint
from origami_ros.nodes import node_class
from origami_ros.nodes.common import param_overrides
from origami_ros.sim.thermal import ThermalParams, temperature_for_stiffness

from ros_helpers import module_domain_id

ARM = ArmFile(name='shifted', model={'kappa': 0.62, 'force_limit': 0.13},
              thermal={'t_glass': 66.0, 's_rigid': 2.3, 's_soft': 0.45},
              stiffness_scale=tuple(np.linspace(0.85, 1.15, 15)),
              tendon_offset_mm=(1.5, -1.0, 0.5))


@pytest.fixture(scope='module')
def ctx(request):
    c = Context()
    rclpy.init(context=c, domain_id=module_domain_id(request))
    yield c
    rclpy.try_shutdown(context=c)


@pytest.fixture(scope='module')
def arm_path(tmp_path_factory):
    return str(ARM.save(tmp_path_factory.mktemp('arm') / 'shifted.yaml'))


class _Pub:
    def __init__(self):
        self.sent = []

    def publish(self, m):
        self.sent.append(list(m.data))


def test_scheduler_heats_for_the_target_on_the_arm_files_curve(ctx, arm_path):
    node = node_class('stiffness_scheduler')(context=ctx, parameter_overrides=param_overrides(
        {'arm_config': arm_path, 'target_stiffness': [1.2]}))
    try:
        sp = node.gate.setpoints
        assert np.allclose(ARM.stiffness(sp), 1.2, atol=1e-6)
        # what the nominal curve asks for would miss the target on this arm
        nominal = temperature_for_stiffness(np.full(15, 1.2), ThermalParams.from_config())
        assert np.abs(ARM.stiffness(nominal) - 1.2).max() > 0.1
        subs = {s.topic_name for s in node.subscriptions}
        assert '/vsj_temperature' in subs and '/vsj_stiffness' not in subs
    finally:
        node.destroy_node()


def test_policy_node_plans_guards_observes_and_commands_on_the_arm_file(ctx, arm_path):
    ck = default_checkpoint('two_obstacles', 'any_goal')
    if ck is None:
        pytest.skip('the shipped any-goal checkpoint is not there')
    node = node_class('policy_node')(context=ctx, parameter_overrides=param_overrides(
        {'checkpoint': str(ck), 'arm_config': arm_path}))
    try:
        p = node.rt.session._plan_model.params                      # the planner's model
        assert (p.kappa, p.force_limit) == pytest.approx((0.62, 0.13))
        lo, hi = node.rt.session._plan_model.design_range           # designs the joints can reach
        assert np.allclose(hi, np.minimum(2.3 * np.asarray(ARM.stiffness_scale), 2.5))
        guard, _ = node.rt._guard_warm.result(timeout=120)  # the guard's model
        gp = guard.__self__.model.params
        assert (gp.kappa, gp.force_limit) == pytest.approx((0.62, 0.13))

        node.pub_cmd = _Pub()
        node._publish(np.array([20.0, 3.0, 0.2]))
        wire = np.asarray(node.pub_cmd.sent[-1]) * 1e3
        assert np.allclose(ARM.pulled_mm(wire), [20.0, 3.0, 0.5])   # 0.2 < offset 0.5: clipped
        js = JointState()
        js.name = ([f'tendon_{k}' for k in (1, 2, 3)] + [f'tendon_{k}_command' for k in (1, 2, 3)]
                   + [f'vsj_{j}_{k}' for j in range(1, 6) for k in (1, 2, 3)])
        js.position = list(wire * 1e-3) + list(wire * 1e-3) + [0.0] * 15
        node._on_joint_states(js)
        assert np.allclose(node.rt.ctl.inputs.get('applied'), [20.0, 3.0, 0.2])   # ours, model D

        T = np.linspace(30.0, 80.0, 15)
        node._on_stiffness(Float64MultiArray(data=list(T)))
        assert np.allclose(node.rt.ctl.inputs.get('vsj_stiffness'),
                           np.clip(ARM.stiffness(T), 0.4, 2.5))
    finally:
        node.destroy_node()
