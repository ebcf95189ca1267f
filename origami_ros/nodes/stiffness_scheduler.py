"""``stiffness_scheduler``: heater setpoints for a target VSJ stiffness (``docs/spec/ros.md``).

The target stiffness (3N values, model units, ordered like S: module 1 faces 1-3, module 2, ...)
comes from the parameter ``target_stiffness``, or from a checkpoint's design file (parameter
``design_file``: a ``design.json`` with key ``stiffness``, or the checkpoint directory holding
it), and later from the topic ``/target_stiffness``. The rules (when a target may be applied,
when the joints are ready) are :class:`origami_ros.control.stiffness_gate.StiffnessGate`; this
node is its glue.

Stiffness may only change while the tendons are released: before publishing the setpoints of a
new target it checks the latest ``/joint_states``; while any tendon's tension exceeds
``load_threshold`` or its displacement exceeds ``displacement_threshold`` (or no fresh
``/joint_states`` is there to tell) it **waits**, says so (rate-limited warning) and publishes no
new setpoints; the previously applied setpoints keep being republished so the heaters hold. A
target the joints already meet (within ``tolerance``) is applied at once: it changes nothing.

``/stiffness_ready`` (std_msgs/Bool, reliable + transient-local, so a late subscriber gets the
current value): true once every VSJ's ``/vsj_stiffness`` has been within ``tolerance`` of its
target for ``settle_time`` after the setpoints were applied; false as soon as a target the
joints do not meet arrives (a target equal to the current one within 1e-9 is not new), when the
stiffness leaves the tolerance (a simulator reset) or goes stale (``input_timeout``). Nothing is
published until this is decided (the first ``/vsj_stiffness``, or ``startup_timeout`` after
start): a restarted scheduler whose joints already have the design's stiffness publishes true
after ``settle_time`` without ever dropping the readiness a running episode relies on.

Topics (relative names; absolute in the default namespace):

=========================  =========================  ===========================================
``/target_stiffness``      sub Float64MultiArray       1 (all VSJs) or 3N target stiffnesses in
                                                       [0.4, 2.5]; invalid: rejected with warning
``/joint_states``          sub sensor_msgs/JointState  ``tendon_1..3`` position (m), effort
``/vsj_stiffness``         sub Float64MultiArray       3N current stiffness (without arm_config)
``/vsj_temperature``       sub Float64MultiArray       3N temperatures, °C (with arm_config)
``/vsj_heater_setpoints``  pub Float64MultiArray       3N setpoints, °C
``/stiffness_ready``       pub std_msgs/Bool           latched (transient-local, depth 1)
=========================  =========================  ===========================================

With ``arm_config`` (an arm file, docs/calibration.md) the setpoints and the readiness are the
file's (:class:`origami_ros.calibration.control.ControllerArm` in the gate).
"""
from __future__ import annotations

import math
import time

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension

from origami_ros.control.design_file import load_design_stiffness
from origami_ros.control.joint_state import tendon_state
from origami_ros.control.stiffness_gate import StiffnessGate
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.validation import per_joint_count_error, validate_array
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED, OrigamiNode, run_node
from origami_ros.sim import thermal

_TH = thermal.ThermalParams.from_config()


class StiffnessScheduler(OrigamiNode):
    """See the module docstring.

    Args:
        **kwargs: passed to ``rclpy.node.Node``.

    Raises:
        StartupError: a refused parameter, or both ``target_stiffness`` and ``design_file``.
    """

    NODE_NAME = 'stiffness_scheduler'

    def __init__(self, **kwargs: object) -> None:
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        self.nv = 3 * self.n
        arm = None
        if p.arm_config:
            from origami_ros.calibration.control import ControllerArm  # noqa: PLC0415
            try:
                arm = ControllerArm.load(p.arm_config, self.n)
            except (OSError, ValueError) as e:
                raise StartupError(f'stiffness_scheduler: {e}') from None
        self.gate = StiffnessGate(self.nv, _TH, start=time.monotonic(), arm=arm,
                                  **self._gate_params())
        self._last_pub = -math.inf
        self._announced: bool | None = None

        q = QOS_DEFAULT
        self.pub_set = self.create_publisher(Float64MultiArray, 'vsj_heater_setpoints', q)
        self.pub_ready = self.create_publisher(Bool, 'stiffness_ready', QOS_LATCHED)
        self.create_subscription(Float64MultiArray, 'target_stiffness', self._on_target_msg, q)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, q)
        if arm is None:
            self.create_subscription(Float64MultiArray, 'vsj_stiffness', self._on_stiffness, q)
        else:
            self.create_subscription(Float64MultiArray, 'vsj_temperature', self._on_stiffness, q)

        initial, source = self._initial_target()
        if initial is not None:
            self._set_target(initial, source)
        self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        self.params_ready()
        # the one start-up line: what it waits for (stiffness_ready is published once the first
        # vsj_stiffness arrives, or startup_timeout s after start)
        self.get_logger().info(
            f'stiffness_scheduler: {self.nv} VSJs, tolerance {p.tolerance:g}, settle '
            f'{p.settle_time:g} s; '
            + (f'target from {source}' if initial is not None else
               'no target stiffness yet (parameter target_stiffness, design_file or topic '
               'target_stiffness)')
            + f'; {self.resolve_topic_name("stiffness_ready")} follows the first '
              f'{self.resolve_topic_name("vsj_stiffness")} (or {p.startup_timeout:g} s); ready')

    @property
    def ready(self) -> bool:
        """The readiness last published (False before the first)."""
        return bool(self._announced)

    # parameters / targets ---------------------------------------------------------------
    def _gate_params(self) -> dict:
        p = self.params
        return dict(tolerance=p.tolerance, settle_time=p.settle_time,
                    load_threshold=p.load_threshold,
                    displacement_threshold=p.displacement_threshold,
                    input_timeout=p.input_timeout, startup_timeout=p.startup_timeout)

    def _initial_target(self) -> tuple[np.ndarray | None, str]:
        ts, df = self.params.target_stiffness, self.params.design_file
        if ts and df:
            raise StartupError('give either target_stiffness or design_file, not both')
        if ts:
            return self._expand(ts, 'parameter target_stiffness'), 'parameter target_stiffness'
        if df:
            return self._expand(load_design_stiffness(df), f'design file {df}'), \
                f'design file {df}'
        return None, ''

    def _expand(self, values: object, source: str) -> np.ndarray:
        arr, why, _ = validate_array(values, None, _TH.s_soft, _TH.s_rigid, name=source)
        if arr is None:
            raise StartupError(why)
        if arr.size == 1:
            arr = np.full(self.nv, arr[0])
        if arr.size != self.nv:
            raise StartupError(f'{source}: {arr.size} stiffness values, need {self.nv} '
                               f'(3 per module, n_modules = {self.n})')
        return arr

    def check_params(self, params: object) -> str | None:
        """Cross-parameter rules: a target of 1 or 3N values, a design that fits the arm."""
        nv = 3 * params.n_modules
        why = per_joint_count_error('target_stiffness', params.target_stiffness, params.n_modules)
        if why:
            return why
        if params.design_file:
            try:
                s = load_design_stiffness(params.design_file)
            except (OSError, ValueError, KeyError) as e:
                return f'design_file = {params.design_file} refused: {e}'
            if s.size not in (1, nv) or np.any(s < _TH.s_soft) or np.any(s > _TH.s_rigid):
                return (f'design_file = {params.design_file} refused: its stiffness must be 1 '
                        f'or {nv} values in [{_TH.s_soft}, {_TH.s_rigid}]')
        return None

    def on_params_changed(self, names: list[str]) -> None:
        """Apply a run-time change (timer, gate thresholds, a new target)."""
        p = self.params
        if 'rate_hz' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        for k, v in self._gate_params().items():
            setattr(self.gate, k, v)
        if 'target_stiffness' in names and p.target_stiffness:
            self._set_target(self._expand(p.target_stiffness, 'target_stiffness'),
                             'parameter target_stiffness')
        if 'design_file' in names and p.design_file:
            df = p.design_file
            self._set_target(self._expand(load_design_stiffness(df), df), f'design file {df}')

    def _on_target_msg(self, msg: Float64MultiArray):
        arr, why, kind = validate_array(msg, None, _TH.s_soft, _TH.s_rigid,
                                        name=self.resolve_topic_name('target_stiffness'))
        if arr is not None and arr.size not in (1, self.nv):
            arr, kind = None, 'length'
            why = (f'{self.resolve_topic_name("target_stiffness")}: expected 1 or {self.nv} '
                   f'values, got {np.asarray(msg.data).size}')
        if arr is None:
            self.warn_throttled(f'target/{kind}', f'{why}; target ignored')
            return
        if arr.size == 1:
            arr = np.full(self.nv, arr[0])
        self._set_target(arr, 'topic target_stiffness')

    def _set_target(self, target: np.ndarray, source: str):
        now = time.monotonic()
        met = self.gate.meets(target, now)
        if not self.gate.set_target(target, now):
            self.get_logger().debug(f'target from {source} equals the current one')
            return
        self.get_logger().info(
            f'new target stiffness from {source}: {np.round(self.gate.target, 3).tolist()} -> '
            f'heater setpoints {np.round(self.gate.setpoints, 1).tolist()} degC'
            + (' (the joints already meet it)' if met else ''))
        self._tick()

    # inputs -----------------------------------------------------------------------------
    def _on_joint_states(self, msg: JointState):
        try:
            disp, ten = tendon_state(msg.name, msg.position, msg.effort)
        except ValueError as e:
            self.warn_throttled('joint_states/rejected',
                                f'{self.resolve_topic_name("joint_states")} rejected: {e}')
            return
        self.gate.set_tendons(disp, ten, time.monotonic())
        if self.gate.pending:
            self._tick()

    def _on_stiffness(self, msg: Float64MultiArray):
        topic = 'vsj_stiffness' if self.gate.arm is None else 'vsj_temperature'
        arr, why, kind = validate_array(msg, self.nv, name=self.resolve_topic_name(topic))
        if arr is None:
            self.warn_throttled(f'{topic}/{kind}', f'{why}; ignored')
        elif self.gate.arm is None:
            self.gate.set_stiffness(arr, time.monotonic())
        else:
            self.gate.set_temperatures(arr, time.monotonic())

    # the decision -----------------------------------------------------------------------
    def _tick(self):
        now = time.monotonic()
        st = self.gate.tick(now)
        if st.waiting:
            if st.waiting_kind == 'no_joint_states':      # normal at start-up
                self.warn_throttled.info('waiting/no_joint_states', st.waiting)
            else:
                self.warn_throttled(f'waiting/{st.waiting_kind}',
                                    st.waiting + '. Release the tendons (command 0).')
        if st.publish_setpoints:
            self._publish_setpoints()
            met = self.gate.meets(self.gate.target, now)
            self.get_logger().info('heater setpoints applied' + (
                ' (the joints already meet the target: nothing changes, the tendons may stay '
                'loaded)' if met else ' (tendons released)'))
        per = self.params.republish_period
        if self.gate.applied and not self.gate.pending and per > 0 and \
                now - self._last_pub >= per:
            self._publish_setpoints()
        self._publish_ready(st.ready)

    def _publish_setpoints(self):
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label='module', size=self.n, stride=self.nv),
                        MultiArrayDimension(label='face', size=3, stride=3)]
        m.data = self.gate.setpoints.tolist()
        self.pub_set.publish(m)
        self._last_pub = time.monotonic()

    def _publish_ready(self, value: bool | None):
        if value is None or value == self._announced:
            return
        self._announced = bool(value)
        self.pub_ready.publish(Bool(data=self._announced))
        self.get_logger().info(f'{self.resolve_topic_name("stiffness_ready")} = '
                               f'{str(self._announced).lower()}')


def main(args: list[str] | None = None) -> int:
    """Run the node (console script ``stiffness_scheduler``)."""
    return run_node(StiffnessScheduler, args)


if __name__ == '__main__':
    raise SystemExit(main())
