"""``device_emulators``: the emulated lab bench, for ``--backend emulated`` and the tests.

Serves :class:`origami_ros.hardware.emulators.rig.EmulatedRig`: a Dynamixel bus and a heater
board on pseudo-terminals (links ``<directory>/servo_bus`` and ``<directory>/heater_board``, the
ports ``hardware_node`` is given), backed by the arm file's model, and publishes the tracker's
``geometry_msgs/PoseStamped`` on ``tracker.topic`` in ``tracker.frame_id`` (the hardware config)
at ``tracker_rate_hz``.

Fault injection (names of ``origami-bringup --fault help``): ``emulator/inject``
(std_msgs/String, the fault's name) -> ``emulator/injected`` (std_msgs/String, transient-local:
JSON ``{"fault", "device", "action", "target", "wall"}``, ``wall`` = ``time.time()`` of the
injection, or ``{"error"}``); service ``emulator/repair`` (std_srvs/Trigger: a person fixed it).
``emulator/ports`` (std_msgs/String, transient-local): JSON ``{"servo_port", "heater_port"}``.
"""
from __future__ import annotations

import json
import os

from geometry_msgs.msg import PoseStamped
from std_msgs.msg import String
from std_srvs.srv import Trigger

from origami_ros.calibration.arm_file import load_arm
from origami_ros.hardware.config import load_hardware_config
from origami_ros.hardware.emulators.rig import EmulatedRig
from origami_ros.node_support.process import StartupError
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED, OrigamiNode, run_node


class DeviceEmulators(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'device_emulators'

    def __init__(self, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        try:
            hw = load_hardware_config(p.hardware_config or None)
            arm = load_arm(p.arm_config or None)
            self.rig = EmulatedRig(arm, hw, p.directory or None, tau=p.tau or None,
                                   seed=p.seed)
        except (ValueError, OSError) as e:
            raise StartupError(f'device_emulators: {e}') from None
        self.frame = hw.tracker.frame_id
        self.pub_pose = self.create_publisher(PoseStamped, hw.tracker.topic, QOS_DEFAULT)
        self.pub_injected = self.create_publisher(String, 'emulator/injected', QOS_LATCHED)
        self.pub_ports = self.create_publisher(String, 'emulator/ports', QOS_LATCHED)
        self.create_subscription(String, 'emulator/inject', self._on_inject, QOS_DEFAULT)
        self.create_service(Trigger, 'emulator/repair', self._on_repair)
        self.pub_ports.publish(String(data=json.dumps({'servo_port': self.rig.servo_port,
                                                       'heater_port': self.rig.heater_port})))
        self._timer = self.create_timer(1.0 / p.tracker_rate_hz, self._tick)
        self.params_ready()
        self.get_logger().info(f'device_emulators: servo bus on {self.rig.servo_port}, heater '
                               f'board on {self.rig.heater_port}, tracker on '
                               f'{self.resolve_topic_name(hw.tracker.topic)} ({self.frame})')

    def _tick(self):
        pose = self.rig.tracker_pose()
        if pose is None:
            return
        p, q = pose
        m = PoseStamped()
        m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = self.frame
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
        (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
         m.pose.orientation.w) = (float(v) for v in q)
        self.pub_pose.publish(m)

    def _on_inject(self, msg: String):
        try:
            out = self.rig.inject(msg.data.strip())
            self.get_logger().warning(f'injected fault {out["fault"]} ({out["device"]} '
                                      f'{out["action"]})')
        except ValueError as e:
            out = {'error': str(e)}
            self.warn_throttled('inject', str(e))
        self.pub_injected.publish(String(data=json.dumps(out)))

    def _on_repair(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        self.rig.repair()
        response.success, response.message = True, 'every emulated device healthy again'
        return response

    def destroy_node(self) -> None:
        """Close the emulated devices, then the node."""
        self.rig.close()
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``device_emulators``).

    The emulators stand for firmware: they ask for a higher scheduling priority (best effort;
    refused without the right, then they run at the normal one).
    """
    try:
        os.nice(-5)
    except OSError:
        pass
    return run_node(DeviceEmulators, args)


if __name__ == '__main__':
    raise SystemExit(main())
