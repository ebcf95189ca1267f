"""``mock_arm``: the arm backend for wiring checks: commands echoed as states, no physics.

Like ros2_control's mock components: ``/joint_states`` reports every tendon at its last
``/tendon_command`` (tension 0) and every fold angle 0, ``/vsj_temperature`` is the last
``/vsj_heater_setpoints`` at once, ``/vsj_stiffness`` the thermoplastic curve at those
temperatures, ``/tip_pose`` and ``/plate_poses`` the straight arm's, ``/collision`` false,
``/tip_source`` ``command``; the same topics, types, QoS and ``/diagnostics`` as every backend
(``docs/arm_contract.md``), so the scheduler, the policy, the recorder and the live view can be
wired and checked without a model or devices. ``/reset`` releases the tendons and the heaters.
"""
from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.nodes.arm_common import (
    model_statuses,
    read_array,
    wire_arm_contract,
)
from origami_ros.nodes.arm_markers import publish_arm_state
from origami_ros.nodes.common import OrigamiNode, run_node
from origami_ros.sim import thermal
from origami_ros.units import MM


class MockArm(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'mock_arm'

    def __init__(self, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - the straight arm, once

        p = self.params
        self.n = p.n_modules
        model = ForwardModel(n_modules=self.n)
        self.d_max_mm = float(model.params.d_max)
        eq = model.solve(np.zeros(3), np.full(3 * self.n, 2.5))
        self.plates = np.asarray(eq.plate_poses)
        self.tip_T = np.eye(4)
        self.tip_T[:3, :3], self.tip_T[:3, 3] = eq.tip_rotation, eq.tip_position
        self.thermal = thermal.ThermalParams.from_config(ambient=p.ambient)
        self.command_mm = np.zeros(3)
        self.setpoints = np.full(3 * self.n, p.ambient)
        self.extras = wire_arm_contract(self, p.diagnostics_rate_hz, self._on_command,
                                        self._on_setpoints, self._on_reset)
        self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        self.params_ready()
        self.get_logger().info(f'mock_arm: {self.n} modules at {p.rate_hz:g} Hz: commands '
                               f'echoed as states (no physics)')

    def _on_command(self, msg: Float64MultiArray) -> None:
        arr = read_array(self, msg, 'tendon_command', 3, 0.0, self.d_max_mm * MM, 'm')
        if arr is None:
            return
        step = self.params.max_command_step
        if step > 0 and np.any(np.abs(arr / MM - self.command_mm) > step / MM + 1e-6):
            self.warn_throttled('tendon_command/jump', f'tendon_command {arr.tolist()} m refused: '
                                f'more than max_command_step = {step:g} m from the echoed one')
            return
        self.command_mm = arr / MM

    def _on_setpoints(self, msg: Float64MultiArray) -> None:
        arr = read_array(self, msg, 'vsj_heater_setpoints', 3 * self.n,
                         self.thermal.setpoint_min, self.thermal.setpoint_max, 'degC')
        if arr is not None:
            self.setpoints = arr

    def _on_reset(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        self.command_mm = np.zeros(3)
        self.setpoints = np.full(3 * self.n, self.params.ambient)
        response.success, response.message = True, 'reset: tendons and heaters released'
        return response

    def _tick(self):
        now = self.get_clock().now()
        stamp, frame = now.to_msg(), self.params.frame_id
        s = thermal.stiffness_from_temperature(self.setpoints, self.thermal)
        publish_arm_state(self, stamp, frame, tip_T=self.tip_T, plate_poses=self.plates,
                          displacement_mm=self.command_mm, fold_angles=np.zeros(3 * self.n),
                          joint_stiffness=s, tension=np.zeros(3), command_mm=self.command_mm,
                          stiffness=s, temperature_c=self.setpoints, collided=False)
        self.pub_markers.publish(MarkerArray())
        self.extras.source('command')
        self.extras.diagnostics(model_statuses(self.n, 'mock', self.command_mm, self.command_mm,
                                               np.zeros(3), self.setpoints, self.setpoints,
                                               'command', 'mock: commands echoed'), now)


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``mock_arm``)."""
    return run_node(MockArm, args)


if __name__ == '__main__':
    raise SystemExit(main())
