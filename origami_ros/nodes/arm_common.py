"""ROS glue shared by the arm backends (``sim_node``, ``mock_arm``, ``hardware_node``).

The arm contract (``docs/arm_contract.md``) beyond ``sim_node``'s original topics: every backend
also publishes

* ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``, reliable, volatile, depth 10): the
  statuses of :mod:`origami_ros.hardware.diagnostics`, at ``diagnostics_rate_hz`` and at once
  when a level changes;
* ``/tip_source`` (``std_msgs/String``): where ``/tip_pose`` came from: ``model``
  (simulated or estimated), ``tracker`` (measured), ``command`` (the mock's echo);
* ``/arm_fault`` (``std_msgs/String``, reliable, **transient-local**): ``''`` while healthy,
  else the latched fault's name and detail (``servo_silent: 3 reads in a row failed ...``);
  ``policy_node`` ends its episode on it.

This module builds those messages and the ``sensor_msgs/JointState`` / ``PoseArray`` of an
equilibrium the way ``sim_node`` does, so the backends cannot drift apart.
"""
from __future__ import annotations

import functools

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.hardware.diagnostics import OK, Status, fmt
from origami_ros.node_support.validation import finite_or, validate_array
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED
from origami_ros.sim.simulator import quaternion_xyzw
from origami_ros.units import MM

__all__ = ['ArmExtras', 'diagnostic_array', 'joint_state', 'plate_array', 'model_statuses',
           'read_array', 'wire_arm_contract',
           'ARM_PUBLISHES', 'ARM_SUBSCRIBES', 'ARM_SERVICES', 'LATCHED_TOPICS']

#: The arm contract (docs/arm_contract.md): what every backend publishes (relative name -> type)
ARM_PUBLISHES: dict[str, str] = {
    'tip_pose': 'geometry_msgs/msg/PoseStamped',
    'joint_states': 'sensor_msgs/msg/JointState',
    'plate_poses': 'geometry_msgs/msg/PoseArray',
    'vsj_stiffness': 'std_msgs/msg/Float64MultiArray',
    'vsj_temperature': 'std_msgs/msg/Float64MultiArray',
    'collision': 'std_msgs/msg/Bool',
    'markers': 'visualization_msgs/msg/MarkerArray',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'tip_source': 'std_msgs/msg/String',
    'arm_fault': 'std_msgs/msg/String',
}
#: ... what it subscribes (a backend may subscribe more, e.g. the hardware's tracker topic)
ARM_SUBSCRIBES: dict[str, str] = {
    'tendon_command': 'std_msgs/msg/Float64MultiArray',
    'vsj_heater_setpoints': 'std_msgs/msg/Float64MultiArray',
}
#: ... and the services it offers
ARM_SERVICES: dict[str, str] = {'reset': 'std_srvs/srv/Trigger'}
#: reliable + transient-local; every other topic is reliable + volatile, depth 10
LATCHED_TOPICS = ('arm_fault',)


def read_array(node: object, msg: Float64MultiArray, topic: str, length: int, lo: float, hi: float,
               unit: str, rejected: str = '', clamped: str = '',
               hint: str = '') -> np.ndarray | None:
    """A backend's array input (``/tendon_command``, ``/vsj_heater_setpoints``), checked.

    Out-of-range values are clamped; a wrong length, NaN or infinity rejects the message. Either
    is a rate-limited warning (key ``<topic>/<kind>``): the reason, ``hint``, then ``rejected``
    or ``clamped`` (what the backend does about it).

    Returns:
        The (clamped) values, or None when rejected.
    """
    arr, why, kind = validate_array(msg, length, lo, hi, clamp=True,
                                    name=node.resolve_topic_name(topic), unit=unit)
    if why:
        node.warn_throttled(f'{topic}/{kind}', why + hint + (rejected if arr is None else clamped))
    return arr


def diagnostic_array(statuses: list[Status], stamp: object) -> DiagnosticArray:
    """A ``DiagnosticArray`` of :class:`~origami_ros.hardware.diagnostics.Status` entries."""
    out = DiagnosticArray()
    out.header.stamp = stamp
    for s in statuses:
        m = DiagnosticStatus()
        m.level = bytes([int(s.level)])
        m.name, m.message, m.hardware_id = s.name, s.message, s.hardware_id
        m.values = [KeyValue(key=str(k), value=fmt(v)) for k, v in s.values.items()]
        out.status.append(m)
    return out


@functools.cache
def _joint_names(n: int) -> tuple[str, ...]:
    return tuple([f'tendon_{k}' for k in (1, 2, 3)]
                 + [f'vsj_{j}_{k}' for j in range(1, n + 1) for k in (1, 2, 3)]
                 + [f'tendon_{k}_command' for k in (1, 2, 3)])


def joint_state(stamp: object, frame: str, n: int, displacement_mm: np.ndarray,
                fold_angles: np.ndarray, stiffness: np.ndarray, tension: np.ndarray,
                command_mm: np.ndarray) -> JointState:
    """``/joint_states`` as ``sim_node`` publishes it (names, m, rad, efforts)."""
    js = JointState()
    js.header.stamp, js.header.frame_id = stamp, frame
    js.name = list(_joint_names(n))
    gam = np.asarray(fold_angles, float).reshape(-1)
    s = np.asarray(stiffness, float).reshape(-1)
    ten = np.asarray(tension, float).reshape(3)
    pos = np.concatenate([np.asarray(displacement_mm, float) * MM, gam,
                          np.asarray(command_mm, float) * MM])
    eff = np.concatenate([ten, s * gam, ten])
    js.position = finite_or(pos, 0.0).tolist()
    js.effort = finite_or(eff, 0.0).tolist()
    return js


def create_state_publishers(node: object, qos: object) -> None:
    """The arm contract's state topics (docs/arm_contract.md), the same on every backend.

    Sets ``node.pub_tip``, ``pub_js``, ``pub_plates``, ``pub_stiff``, ``pub_temp``, ``pub_coll``
    and ``pub_markers``.
    """
    node.pub_tip = node.create_publisher(PoseStamped, 'tip_pose', qos)
    node.pub_js = node.create_publisher(JointState, 'joint_states', qos)
    node.pub_plates = node.create_publisher(PoseArray, 'plate_poses', qos)
    node.pub_stiff = node.create_publisher(Float64MultiArray, 'vsj_stiffness', qos)
    node.pub_temp = node.create_publisher(Float64MultiArray, 'vsj_temperature', qos)
    node.pub_coll = node.create_publisher(Bool, 'collision', qos)
    node.pub_markers = node.create_publisher(MarkerArray, 'markers', qos)


def pose_msg(T: np.ndarray, quat_xyzw: np.ndarray | None = None, out: Pose | None = None) -> Pose:
    """``geometry_msgs/Pose`` (m) of a homogeneous transform (4, 4) in mm.

    ``quat_xyzw``: its rotation's quaternion when already known (one batched conversion for
    many poses costs about what one costs); ``out``: a ``Pose`` to fill (and return) instead
    of a new one.
    """
    p = Pose() if out is None else out
    p.position.x, p.position.y, p.position.z = (float(v) * MM for v in T[:3, 3])
    q = quaternion_xyzw(T[:3, :3]) if quat_xyzw is None else quat_xyzw
    o = p.orientation                     # Pose() made one: fill it, not a second
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return p


def vsj_array_layout(msg: Float64MultiArray, n: int) -> Float64MultiArray:
    """Give a per-VSJ array (3N values) its module x face layout; returns ``msg``."""
    msg.layout.dim = [MultiArrayDimension(label='module', size=n, stride=3 * n),
                      MultiArrayDimension(label='face', size=3, stride=3)]
    return msg


def plate_array(stamp: object, frame: str, plate_poses: np.ndarray) -> PoseArray:
    """``/plate_poses`` of plate poses (N+1, 4x4, mm)."""
    pa = PoseArray()
    pa.header.stamp, pa.header.frame_id = stamp, frame
    Ts = np.asarray(plate_poses, float).reshape(-1, 4, 4)
    quats = quaternion_xyzw(Ts[:, :3, :3]) if len(Ts) else np.zeros((0, 4))
    pa.poses = [pose_msg(T, q) for T, q in zip(Ts, quats)]
    return pa


def model_statuses(n: int, hardware_id: str, displacement_mm: np.ndarray, command_mm: np.ndarray,
                   tension: np.ndarray, temperature_c: np.ndarray, setpoint_c: np.ndarray,
                   tip_source: str, note: str = '') -> list[Status]:
    """The statuses of a backend without devices (simulator, mock): all OK, its values."""
    out = [Status('arm: servo bus', OK, f'{hardware_id}: no bus', hardware_id)]
    for k in range(3):
        out.append(Status(f'arm: servo tendon_{k + 1}', OK, hardware_id, hardware_id,
                          {'displacement_mm': float(displacement_mm[k]),
                           'command_mm': float(command_mm[k]), 'tension': float(tension[k])}))
    out.append(Status('arm: heater board', OK, f'{hardware_id}: no board', hardware_id))
    for i in range(3 * n):
        j, f = divmod(i, 3)
        out.append(Status(f'arm: heater vsj_{j + 1}_{f + 1}', OK, hardware_id, hardware_id,
                          {'temperature_c': float(temperature_c[i]),
                           'setpoint_c': float(setpoint_c[i])}))
    out.append(Status('arm: tracker', OK, f'tip from the {tip_source}', hardware_id,
                      {'source': tip_source}))
    out.append(Status('arm: safety', OK, note or 'no fault', hardware_id, {'fault': ''}))
    return out


class ArmExtras:
    """The publishers every backend adds (``diagnostics``, ``tip_source``, ``arm_fault``)."""

    def __init__(self, node: object, rate_hz: float = 1.0):
        self.node = node
        self.pub_diag = node.create_publisher(DiagnosticArray, 'diagnostics', QOS_DEFAULT)
        self.pub_source = node.create_publisher(String, 'tip_source', QOS_DEFAULT)
        self.pub_fault = node.create_publisher(String, 'arm_fault', QOS_LATCHED)
        self.period = 1.0 / rate_hz if rate_hz > 0 else float('inf')
        self._last = -float('inf')
        self._levels: dict[str, int] = {}
        self.fault = None
        self.set_fault('')

    def set_fault(self, text: str) -> None:
        """Publish ``arm_fault`` when it changes."""
        if text != self.fault:
            self.fault = text
            self.pub_fault.publish(String(data=text))

    def source(self, src: str) -> None:
        """Publish where ``/tip_pose`` came from."""
        self.pub_source.publish(String(data=src))

    def due(self, now: object) -> bool:
        """Whether the rate alone would publish ``/diagnostics`` now.

        A backend whose levels cannot change (the simulator's) builds its statuses only then.
        """
        return now.nanoseconds * 1e-9 - self._last >= self.period

    def diagnostics(self, statuses: list[Status], now: object, force: bool = False) -> bool:
        """Publish at the rate, or at once when any level changed; whether it was published."""
        t = now.nanoseconds * 1e-9
        levels = {s.name: s.level for s in statuses}
        if not force and levels == self._levels and t - self._last < self.period:
            return False
        self._levels, self._last = levels, t
        self.pub_diag.publish(diagnostic_array(statuses, now.to_msg()))
        return True


def wire_arm_contract(node: object, diagnostics_rate_hz: float, on_command: object,
                      on_setpoints: object, on_reset: object) -> ArmExtras:
    """The arm contract on ``node``, the same start-up on every backend (docs/arm_contract.md).

    The state publishers (:func:`create_state_publishers`), the :class:`ArmExtras`, the
    subscriptions of :data:`ARM_SUBSCRIBES` (``tendon_command`` to ``on_command``,
    ``vsj_heater_setpoints`` to ``on_setpoints``) and the ``reset`` service (``on_reset``), all
    on :data:`QOS_DEFAULT`.

    Returns:
        The extras (``/diagnostics``, ``/tip_source``, ``/arm_fault``) at ``diagnostics_rate_hz``.
    """
    create_state_publishers(node, QOS_DEFAULT)
    extras = ArmExtras(node, diagnostics_rate_hz)
    node.create_subscription(Float64MultiArray, 'tendon_command', on_command, QOS_DEFAULT)
    node.create_subscription(Float64MultiArray, 'vsj_heater_setpoints', on_setpoints,
                             QOS_DEFAULT)
    node.create_service(Trigger, 'reset', on_reset)
    return extras
