"""``stiffness_scheduler``: heater setpoints for a target VSJ stiffness (``../shared/spec/ros.md``).

The target stiffness (3N values, model units, ordered like S: module 1 faces 1-3, module 2, ...)
comes from the parameter ``target_stiffness``, or from a checkpoint's design file (parameter
``design_file``: a ``design.json`` with key ``stiffness``, or the checkpoint directory holding
it), and later from the topic ``/target_stiffness``. The scheduler inverts the thermoplastic
curve (:func:`origami_ros.thermal.temperature_for_stiffness`) and publishes the heater setpoints.

Stiffness may only change while the tendons are released: before publishing the setpoints of a
new target it checks the latest ``/joint_states``; while any tendon's tension exceeds
``load_threshold`` or its achieved displacement exceeds ``displacement_threshold`` (or no fresh
``/joint_states`` is there to tell) it **waits**, says so (rate-limited warning) and publishes no
new setpoints; the previously applied setpoints keep being republished so the heaters hold.

``/stiffness_ready`` (std_msgs/Bool, reliable + transient-local, so a late subscriber gets the
current value) is false at start, false as soon as a new target arrives (a target equal to the
current one within 1e-9 is not new), and true once every VSJ's ``/vsj_stiffness`` has been within
``tolerance`` of its target continuously for ``settle_time`` seconds after the setpoints were
applied. It also turns false if the stiffness later leaves the tolerance (e.g. after a simulator
reset) or ``/vsj_stiffness`` goes stale for longer than ``input_timeout``.

Topics:

=========================  =========================  ===========================================
``/target_stiffness``      sub Float64MultiArray       1 (all VSJs) or 3N target stiffnesses in
                                                       [0.4, 2.5]; invalid: rejected with warning
``/joint_states``          sub sensor_msgs/JointState  ``tendon_1..3`` position (m), effort
``/vsj_stiffness``         sub Float64MultiArray       3N current stiffness
``/vsj_heater_setpoints``  pub Float64MultiArray       3N setpoints, °C
``/stiffness_ready``       pub std_msgs/Bool           latched (transient-local, depth 1)
=========================  =========================  ===========================================
"""
from __future__ import annotations

import math
import time
from typing import List, Optional

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension

from origami_ros import thermal
from origami_ros.control import load_design_stiffness
from origami_ros.nodes.common import (QOS_DEFAULT, QOS_LATCHED, OrigamiNode, StartupError,
                                      run_node, validate_array)

_TH = thermal.ThermalParams.from_config()


class StiffnessScheduler(OrigamiNode):
    """See the module docstring."""

    NODE_NAME = 'stiffness_scheduler'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        self.n = int(self.params.n_modules)
        self.nv = 3 * self.n

        self.target: Optional[np.ndarray] = None
        self.setpoints: Optional[np.ndarray] = None     # of the current target
        self.applied: Optional[np.ndarray] = None       # last setpoints actually published
        self.pending = False                            # target not yet applied (waiting)
        self.ready = False
        self._within_since: Optional[float] = None
        self._last_pub = -math.inf
        self._js: Optional[JointState] = None
        self._js_time = -math.inf
        self._stiff: Optional[np.ndarray] = None
        self._stiff_time = -math.inf

        q = QOS_DEFAULT
        self.pub_set = self.create_publisher(Float64MultiArray, 'vsj_heater_setpoints', q)
        self.pub_ready = self.create_publisher(Bool, 'stiffness_ready', QOS_LATCHED)
        self.create_subscription(Float64MultiArray, 'target_stiffness', self._on_target_msg, q)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, q)
        self.create_subscription(Float64MultiArray, 'vsj_stiffness', self._on_stiffness, q)
        self._publish_ready(False, force=True)

        initial, source = self._initial_target()
        if initial is not None:
            self._set_target(initial, source)
        else:
            self.get_logger().info('no target stiffness yet (parameter target_stiffness, '
                                   'design_file or topic /target_stiffness)')
        self._timer = self.create_timer(1.0 / self.params.rate_hz, self._tick)
        self.params_ready()

    # targets ----------------------------------------------------------------------------
    def _initial_target(self):
        ts, df = self.params.target_stiffness, self.params.design_file
        if ts and df:
            raise StartupError('give either target_stiffness or design_file, not both')
        if ts:
            return self._expand(ts, 'parameter target_stiffness'), 'parameter target_stiffness'
        if df:
            s = load_design_stiffness(df)
            return self._expand(s, f'design file {df}'), f'design file {df}'
        return None, ''

    def _expand(self, values, source: str) -> np.ndarray:
        arr, why, _ = validate_array(values, None, _TH.s_soft, _TH.s_rigid, name=source)
        if arr is None:
            raise StartupError(why)
        if arr.size == 1:
            arr = np.full(self.nv, arr[0])
        if arr.size != self.nv:
            raise StartupError(f'{source}: {arr.size} stiffness values, need {self.nv} '
                               f'(3 per module, n_modules = {self.n})')
        return arr

    def check_params(self, params) -> Optional[str]:
        """Cross-parameter rules: a target of 1 or 3N values, and a design file whose stiffness
        fits the arm."""
        nv = 3 * params.n_modules
        if len(params.target_stiffness) not in (0, 1, nv):
            return (f'target_stiffness = {params.target_stiffness} refused: need 1 or '
                    f'3*n_modules = {nv} values, got {len(params.target_stiffness)}')
        if params.design_file:
            s = load_design_stiffness(params.design_file)     # readable: checked by the schema
            if s.size not in (1, nv) or np.any(s < _TH.s_soft) or np.any(s > _TH.s_rigid):
                return (f'design_file = {params.design_file} refused: its stiffness must be 1 '
                        f'or {nv} values in [{_TH.s_soft}, {_TH.s_rigid}]')
        return None

    def on_params_changed(self, names: List[str]) -> None:
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if 'rate_hz' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / self.params.rate_hz, self._tick)
        if 'target_stiffness' in names and self.params.target_stiffness:
            self._set_target(self._expand(self.params.target_stiffness, 'target_stiffness'),
                             'parameter target_stiffness')
        if 'design_file' in names and self.params.design_file:
            df = self.params.design_file
            self._set_target(self._expand(load_design_stiffness(df), df), f'design file {df}')

    def _on_target_msg(self, msg: Float64MultiArray):
        arr, why, kind = validate_array(msg, None, _TH.s_soft, _TH.s_rigid,
                                        name=self.resolve_topic_name('target_stiffness'))
        if arr is not None and arr.size not in (1, self.nv):
            arr, why, kind = None, (f'target_stiffness: expected 1 or {self.nv} values, got '
                                    f'{arr.size}'), 'length'
        if arr is None:
            self.warn_throttled(f'target/{kind}',
                                f'{why}; target ignored')
            return
        if arr.size == 1:
            arr = np.full(self.nv, arr[0])
        self._set_target(arr, 'topic /target_stiffness')

    def _set_target(self, target: np.ndarray, source: str):
        if self.target is not None and np.allclose(target, self.target, rtol=0, atol=1e-9):
            self.get_logger().debug(f'target from {source} equals the current one')
            return
        self.target = np.asarray(target, float).copy()
        self.setpoints = np.clip(thermal.temperature_for_stiffness(self.target, _TH),
                                 _TH.setpoint_min, _TH.setpoint_max)
        self.pending = True
        self._within_since = None
        self._publish_ready(False)
        self.get_logger().info(
            f'new target stiffness from {source}: {np.round(self.target, 3).tolist()} -> heater '
            f'setpoints {np.round(self.setpoints, 1).tolist()} degC')
        self._try_apply()

    # inputs -----------------------------------------------------------------------------
    def _on_joint_states(self, msg: JointState):
        self._js = msg
        self._js_time = time.monotonic()
        if self.pending:
            self._try_apply()

    def _on_stiffness(self, msg: Float64MultiArray):
        arr, why, kind = validate_array(msg, self.nv,
                                        name=self.resolve_topic_name('vsj_stiffness'))
        if arr is None:
            self.warn_throttled(f'vsj_stiffness/{kind}', f'{why}; ignored')
            return
        self._stiff = arr
        self._stiff_time = time.monotonic()

    def tendon_load(self):
        """``(loaded: bool | None, description)``: None when unknown (no/stale/bad joint states)."""
        if self._js is None:
            return None, 'no /joint_states received yet'
        age = time.monotonic() - self._js_time
        if age > self.params.input_timeout:
            return None, f'/joint_states is stale ({age:.1f} s old)'
        names = list(self._js.name)
        pos, eff = list(self._js.position), list(self._js.effort)
        tension, disp = [], []
        for k in (1, 2, 3):
            nm = f'tendon_{k}'
            if nm not in names:
                return None, f'/joint_states has no joint {nm}'
            i = names.index(nm)
            d = pos[i] if i < len(pos) else math.nan
            t = eff[i] if i < len(eff) else math.nan
            if not (math.isfinite(d) and math.isfinite(t)):
                return None, f'/joint_states has no finite position/effort for {nm}'
            tension.append(t)
            disp.append(d)
        lt, dt = self.params.load_threshold, self.params.displacement_threshold
        loaded = [k + 1 for k in range(3) if tension[k] > lt or disp[k] > dt]
        desc = (f'tendon tension {np.round(tension, 4).tolist()} (threshold {lt:g}), '
                f'displacement {np.round(np.asarray(disp) * 1e3, 2).tolist()} mm '
                f'(threshold {dt * 1e3:g} mm)')
        if loaded:
            return True, f'tendon(s) {loaded} loaded: {desc}'
        return False, desc

    def _try_apply(self):
        if not self.pending:
            return
        loaded, desc = self.tendon_load()
        if loaded is None or loaded:
            msg = (f'waiting to change stiffness: stiffness may only change while the tendons '
                   f'are released; {desc}')
            if self._js is None:      # normal at start-up: the arm is not up yet
                self.warn_throttled.info('waiting/no_joint_states', msg)
            else:
                self.warn_throttled('waiting/' + ('unknown' if loaded is None else 'loaded'),
                                    msg + '. Release the tendons (command 0).')
            return
        self.pending = False
        self._within_since = None
        self._publish_setpoints()
        self.get_logger().info(f'tendons released ({desc}); heater setpoints applied')

    # outputs ----------------------------------------------------------------------------
    def _publish_setpoints(self):
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label='module', size=self.n, stride=self.nv),
                        MultiArrayDimension(label='face', size=3, stride=3)]
        m.data = self.setpoints.tolist()
        self.pub_set.publish(m)
        self.applied = self.setpoints.copy()
        self._last_pub = time.monotonic()

    def _publish_ready(self, value: bool, force: bool = False):
        if value != self.ready or force:
            self.ready = bool(value)
            self.pub_ready.publish(Bool(data=self.ready))
            if not force:
                self.get_logger().info(f'/stiffness_ready = {str(self.ready).lower()}')

    def _tick(self):
        now = time.monotonic()
        if self.pending:
            self._try_apply()
        per = self.params.republish_period
        if self.applied is not None and not self.pending and per > 0 \
                and now - self._last_pub >= per:
            self._publish_setpoints()
        if self.pending or self.applied is None or self.target is None:
            return
        if self._stiff is None or now - self._stiff_time > self.params.input_timeout:
            self._within_since = None
            if self.ready:
                self.warn_throttled('stiffness_stale', '/vsj_stiffness is stale; not ready')
            self._publish_ready(False)
            return
        err = np.abs(self._stiff - self.target)
        if np.all(err <= self.params.tolerance):
            if self._within_since is None:
                self._within_since = now
            if now - self._within_since >= self.params.settle_time:
                self._publish_ready(True)
        else:
            self._within_since = None
            self._publish_ready(False)


def main(args=None):
    return run_node(StiffnessScheduler, args)


if __name__ == '__main__':
    raise SystemExit(main())
