"""``sim_node``: the simulated origami manipulator (``../shared/spec/ros.md``, *sim_node*).

Every tick (``rate_hz``) it advances the VSJ temperatures towards the heater setpoints (first-order
lag, :mod:`origami_ros.thermal`), maps them to stiffness through the thermoplastic curve, solves
the forward model for the commanded tendon displacements warm-started from its last equilibrium
(quasi-static, :class:`origami_ros.model.ForwardModel`) and publishes the state.

Subscriptions (reliable, volatile, depth 10):

=========================  ==========================  =============================================
topic                      type                        content
=========================  ==========================  =============================================
``/tendon_command``        std_msgs/Float64MultiArray  3 absolute tendon displacements, m, in
                                                       [0, 0.170]; outside: clamped with a warning
``/vsj_heater_setpoints``  std_msgs/Float64MultiArray  3N heater setpoints, °C, ordered like S
                                                       (module 1 faces 1-3, module 2, ...); outside
                                                       [setpoint_min, setpoint_max]: clamped
=========================  ==========================  =============================================

Wrong length, NaN or infinity: the message is rejected (the previous command stays) with a
rate-limited warning naming the problem.

Publications (reliable, volatile, depth 10; stamped messages carry ``frame_id``):

==================  ===============================  ==============================================
``/tip_pose``       geometry_msgs/PoseStamped        tip (centre of the last plate's top face), m
``/joint_states``   sensor_msgs/JointState           ``tendon_1..3``: position = achieved
                                                     displacement (m), effort = tension (model
                                                     units per mm); ``vsj_<module>_<face>``:
                                                     position = fold angle gamma (rad), effort =
                                                     elastic hinge moment s*gamma (model units)
``/plate_poses``    geometry_msgs/PoseArray          N+1 plate poses (bottom-face centres, base
                                                     first), m
``/vsj_stiffness``  std_msgs/Float64MultiArray       3N stiffness (model units), layout N x 3
``/vsj_temperature`` std_msgs/Float64MultiArray      3N temperatures, °C, layout N x 3
``/collision``      std_msgs/Bool                    arm closer than ``clearance`` to an obstacle of
                                                     the task
``/markers``        visualization_msgs/MarkerArray   ns ``links`` (vertical links and VSJ chords),
                                                     ``plates`` (plate outlines), ``obstacles``,
                                                     ``goal``; at ``marker_rate_hz``
==================  ===============================  ==============================================

Service ``/reset`` (std_srvs/Trigger): tendons released (command 0), straight arm, joint
temperatures and heater setpoints back to ``ambient``.

Choices: with ``immediate_command`` (default) a changed tendon command is solved and published at
once and the next periodic tick follows one period later, so the rate stays ``rate_hz`` while the
command-to-pose latency drops from up to one period to the solve time. The thermal state advances by the measured time between ticks (node clock, capped at 5
periods), so the lag follows real time even when a tick is late; heaters can also cool (a setpoint
below the current temperature is followed with the same lag). A solve that raises or does not
converge keeps the last good equilibrium (warning, rate-limited) and is retried next tick from
it. When neither the command nor the stiffness changed and the last solve converged the solve is
skipped. The solver runs single-threaded (``numba.set_num_threads(1)``): for one solve per tick
that is much faster than waking numba's worker threads. Nothing non-finite is ever published
(every outgoing array is checked).
"""
from __future__ import annotations

import math
import threading
import time
from typing import List, Optional

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, ColorRGBA, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from origami_ros import thermal
from origami_ros.model import ForwardModel
from origami_ros.nodes.common import QOS_DEFAULT, OrigamiNode, run_node, validate_array

try:
    from origami_ros.envs import collision as _collision
except ImportError:  # pragma: no cover - collision module not there yet
    _collision = None

MM = 1e-3  # mm -> m

_TH = thermal.ThermalParams.from_config()
# ------------------------------------------------------------------------------------------
# tasks
# ------------------------------------------------------------------------------------------

def load_tasks() -> dict:
    """``tasks`` mapping of ``config/tasks.yaml`` ({} when missing or malformed)."""
    from origami_ros.paths import load_config
    try:
        cfg = load_config('tasks')
    except (FileNotFoundError, OSError):
        return {}
    except Exception:  # malformed YAML: treat as no tasks (the check names the task)
        return {}
    tasks = cfg.get('tasks', cfg) if isinstance(cfg, dict) else {}
    return tasks if isinstance(tasks, dict) else {}


def parse_task(task) -> tuple:
    """``(goal (3,) mm or None, obstacles (K, 5) mm)`` of one task entry.

    Accepts ``goal: [x, y, z]`` (mm) and ``obstacles`` as a list of ``[x0, y_lo, y_hi, z_lo,
    z_hi]`` or of mappings (``{x0, y: [lo, hi], z: [lo, hi]}`` / ``{x0, y_lo, ...}``).
    """
    if not isinstance(task, dict):
        raise ValueError(f'expected a mapping, got {type(task).__name__}')
    goal = task.get('goal', task.get('goal_mm'))
    if goal is not None:
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (3,) or not np.isfinite(goal).all():
            raise ValueError(f'goal must be 3 finite numbers (mm), got {task.get("goal")}')
    obs = task.get('obstacles') or []
    if _collision is not None:
        arr = _collision.obstacle_arrays(obs)
    else:
        rows = []
        for o in obs:
            if isinstance(o, dict):
                if 'y' in o:
                    rows.append([o['x0'], o['y'][0], o['y'][1], o['z'][0], o['z'][1]])
                else:
                    rows.append([o['x0'], o['y_lo'], o['y_hi'], o['z_lo'], o['z_hi']])
            else:
                rows.append(list(o))
        arr = np.asarray(rows, dtype=float).reshape(-1, 5)
    if not np.isfinite(arr).all():
        raise ValueError('obstacle bounds must be finite')
    return goal, arr


# ------------------------------------------------------------------------------------------
# geometry helpers
# ------------------------------------------------------------------------------------------

def quat_from_matrix(R: np.ndarray) -> tuple:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return tuple(float(v) for v in q)


def pose_msg(T: np.ndarray) -> Pose:
    """``geometry_msgs/Pose`` (m) of a homogeneous transform in mm."""
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) * MM for v in T[:3, 3])
    x, y, z, w = quat_from_matrix(T[:3, :3])
    p.orientation = Quaternion(x=x, y=y, z=z, w=w)
    return p


def _layout(msg: Float64MultiArray, n: int) -> Float64MultiArray:
    msg.layout.dim = [MultiArrayDimension(label='module', size=n, stride=3 * n),
                      MultiArrayDimension(label='face', size=3, stride=3)]
    return msg


# ------------------------------------------------------------------------------------------
# node
# ------------------------------------------------------------------------------------------

class SimNode(OrigamiNode):
    """The simulated manipulator. See the module docstring for topics and parameters."""

    NODE_NAME = 'sim_node'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)

        self.n = int(self.params.n_modules)
        self.fm = ForwardModel(n_modules=self.n)
        self._numba_thread = None
        self._single_thread_solver()
        self.d_max_m = self.fm.params.d_max * MM
        self._thermal_params = _TH
        self.temperature = np.full(3 * self.n, self.params.ambient)
        init_s = self.params.initial_stiffness
        if init_s:
            s0 = np.broadcast_to(np.asarray(init_s, float), (3 * self.n,))
            self.temperature = thermal.temperature_for_stiffness(s0, _TH)
        self.setpoint = self.temperature.copy()
        self.command_mm = np.zeros(3)
        self.stiffness = self._stiffness()
        self.eq = self.fm.solve(np.zeros(3), self.stiffness)
        self._last_solved = (self.command_mm.copy(), self.stiffness.copy())
        self._load_task(self.params.task)

        self.tendon_names = [f'tendon_{k}' for k in (1, 2, 3)]
        self.vsj_names = [f'vsj_{j}_{k}' for j in range(1, self.n + 1) for k in (1, 2, 3)]

        q = QOS_DEFAULT
        self.pub_tip = self.create_publisher(PoseStamped, 'tip_pose', q)
        self.pub_js = self.create_publisher(JointState, 'joint_states', q)
        self.pub_plates = self.create_publisher(PoseArray, 'plate_poses', q)
        self.pub_stiff = self.create_publisher(Float64MultiArray, 'vsj_stiffness', q)
        self.pub_temp = self.create_publisher(Float64MultiArray, 'vsj_temperature', q)
        self.pub_coll = self.create_publisher(Bool, 'collision', q)
        self.pub_markers = self.create_publisher(MarkerArray, 'markers', q)
        self.create_subscription(Float64MultiArray, 'tendon_command', self._on_command, q)
        self.create_subscription(Float64MultiArray, 'vsj_heater_setpoints', self._on_setpoints,
                                 q)
        self.create_service(Trigger, 'reset', self._on_reset)

        self._timer = None
        self._last_immediate = -math.inf
        self._last_tick: Optional[float] = None
        self._last_markers = -math.inf
        self._markers_delete_all = True
        self.tick_count = 0
        self.solve_time = 0.0
        self._make_timer()
        self.params_ready()
        self.get_logger().info(
            f'sim_node: {self.n} modules at {self.params.rate_hz:g} Hz, frame {self.params.frame_id}, '
            f'task {self.params.task or "(none)"}, tau {self.params.tau:g} s; ready')

    # parameters -------------------------------------------------------------------------
    def check_params(self, params) -> Optional[str]:
        """Cross-parameter rules: heater range ordered, initial_stiffness of 1 or 3N values."""
        if not params.setpoint_min < params.setpoint_max:
            return (f'setpoint_min = {params.setpoint_min} / setpoint_max = '
                    f'{params.setpoint_max} refused: setpoint_min must be below setpoint_max')
        n = 3 * params.n_modules
        if len(params.initial_stiffness) not in (0, 1, n):
            return (f'initial_stiffness = {params.initial_stiffness} refused: need 1 or '
                    f'3*n_modules = {n} values, got {len(params.initial_stiffness)}')
        return None

    def on_params_changed(self, names: List[str]) -> None:
        if 'rate_hz' in names:
            self._make_timer()
            self.get_logger().info(f'rate_hz now {self.params.rate_hz:g} Hz')
        if 'task' in names:
            self._load_task(self.params.task)
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if 'setpoint_min' in names or 'setpoint_max' in names:
            self.setpoint = np.clip(self.setpoint, self.params.setpoint_min, self.params.setpoint_max)

    def _make_timer(self):
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(1.0 / self.params.rate_hz, self._tick)

    def _load_task(self, name: str):
        self.goal_mm, self.obstacles = None, np.zeros((0, 5))
        if name:
            self.goal_mm, self.obstacles = parse_task(load_tasks()[name])
        self._markers_delete_all = True

    # inputs -----------------------------------------------------------------------------
    def _on_command(self, msg: Float64MultiArray):
        arr, why, kind = validate_array(msg, 3, 0.0, self.d_max_m, clamp=True,
                                        name=self.resolve_topic_name('tendon_command'), unit='m')
        if why:
            hint = ''
            if arr is not None and np.any(np.asarray(msg.data, float) > self.d_max_m) \
                    and np.all(np.asarray(msg.data, float) <= self.fm.params.d_max):
                hint = ' (commands are in metres; was this in mm?)'
            verdict = 'ignored, keeping the previous command' if arr is None else ''
            self.warn_throttled(f'tendon_command/{kind}',
                                f'{why}{hint}' + (f'; {verdict}' if verdict else ''))
        if arr is not None:
            new = np.clip(arr / MM, 0.0, self.fm.params.d_max)
            changed = not np.array_equal(new, self.command_mm)
            self.command_mm = new
            if changed and self.params.immediate_command:
                now = time.monotonic()
                if now - self._last_immediate >= 1.0 / self.params.rate_hz:
                    self._last_immediate = now
                    self._tick()
                    self._timer.reset()

    def _on_setpoints(self, msg: Float64MultiArray):
        lo, hi = self.params.setpoint_min, self.params.setpoint_max
        arr, why, kind = validate_array(msg, 3 * self.n, lo, hi, clamp=True,
                                        name=self.resolve_topic_name('vsj_heater_setpoints'),
                                        unit='degC')
        if why:
            verdict = '; ignored, keeping the previous setpoints' if arr is None else \
                ' to the safe heater range'
            self.warn_throttled(f'vsj_heater_setpoints/{kind}', why + verdict)
        if arr is not None:
            self.setpoint = arr

    def _on_reset(self, request, response):
        amb = self.params.ambient
        self.command_mm = np.zeros(3)
        self.temperature = np.full(3 * self.n, amb)
        self.setpoint = self.temperature.copy()
        self.stiffness = self._stiffness()
        self.eq = self.fm.solve(np.zeros(3), self.stiffness)
        self._last_solved = (self.command_mm.copy(), self.stiffness.copy())
        self._last_tick = None
        response.success = True
        response.message = (f'reset: tendons released, arm straight, VSJ temperatures and heater '
                            f'setpoints at ambient {amb:g} degC')
        self.get_logger().info(response.message)
        self._publish(self.get_clock().now())
        return response

    # simulation -------------------------------------------------------------------------
    def _stiffness(self) -> np.ndarray:
        s = thermal.stiffness_from_temperature(self.temperature, self._thermal_params)
        return np.clip(s, self.fm.params.s_min, self.fm.params.s_max)

    def _tick(self):
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        period = 1.0 / self.params.rate_hz
        dt = period if self._last_tick is None else min(max(t - self._last_tick, 0.0),
                                                         5.0 * period)
        self._last_tick = t
        if dt > 0:
            T = thermal.heater_step(self.temperature, self.setpoint, dt, self.params.tau)
            if np.isfinite(T).all():
                self.temperature = T
        self.stiffness = self._stiffness()
        self._solve()
        self._publish(now)
        self.tick_count += 1

    def _single_thread_solver(self):
        # The model's kernels are numba ``parallel=True`` over the batch axis; for the batch of
        # one solved per tick, waking worker threads costs more (~5 ms on a busy 2-core machine)
        # than the solve itself (~0.2 ms). numba's thread count is per calling thread.
        tid = threading.get_ident()
        if tid != self._numba_thread:
            self._numba_thread = tid
            try:
                import numba
                numba.set_num_threads(1)
            except Exception:  # pragma: no cover - numba missing / not parallel
                pass

    def _solve(self):
        D, S = self.command_mm, self.stiffness
        lastD, lastS = self._last_solved
        if np.array_equal(D, lastD) and np.array_equal(S, lastS) and bool(self.eq.converged):
            return
        self._single_thread_solver()
        t0 = time.perf_counter()
        try:
            eq = self.fm.solve(D, S, start=self.eq)
        except (ValueError, FloatingPointError, ArithmeticError) as e:
            self.warn_throttled('solve/error', f'forward model refused the state ({e}); keeping '
                                               'the last equilibrium')
            return
        finally:
            self.solve_time = time.perf_counter() - t0
        ok = bool(eq.converged) and all(np.isfinite(np.asarray(getattr(eq, f))).all() for f in (
            'tip_position', 'tip_rotation', 'plate_poses', 'vsj_angles', 'tendon_displacement',
            'tendon_tension'))
        if not ok:
            self.warn_throttled(
                'solve/not_converged',
                f'forward model did not converge for D = {np.round(D, 3).tolist()} mm '
                f'after {int(eq.iterations)} iterations; keeping the last good equilibrium')
            return
        self.eq = eq
        self._last_solved = (D.copy(), S.copy())

    # outputs ----------------------------------------------------------------------------
    def _publish(self, now):
        eq = self.eq
        stamp = now.to_msg()
        frame = self.params.frame_id

        T_tip = np.eye(4)
        T_tip[:3, :3] = eq.tip_rotation
        T_tip[:3, 3] = eq.tip_position
        tip = PoseStamped()
        tip.header.stamp, tip.header.frame_id = stamp, frame
        tip.pose = pose_msg(T_tip)
        self.pub_tip.publish(tip)

        js = JointState()
        js.header.stamp, js.header.frame_id = stamp, frame
        js.name = self.tendon_names + self.vsj_names
        gam = np.asarray(eq.vsj_angles, float).reshape(-1)
        s = np.asarray(eq.stiffness, float).reshape(-1)
        pos = np.concatenate([np.asarray(eq.tendon_displacement, float) * MM, gam])
        eff = np.concatenate([np.asarray(eq.tendon_tension, float), s * gam])
        js.position = np.nan_to_num(pos, nan=0.0, posinf=0.0, neginf=0.0).tolist()
        js.effort = np.nan_to_num(eff, nan=0.0, posinf=0.0, neginf=0.0).tolist()
        self.pub_js.publish(js)

        pa = PoseArray()
        pa.header.stamp, pa.header.frame_id = stamp, frame
        pa.poses = [pose_msg(T) for T in eq.plate_poses]
        self.pub_plates.publish(pa)

        ms = _layout(Float64MultiArray(), self.n)
        ms.data = np.nan_to_num(self.stiffness, nan=self.fm.params.s_max).tolist()
        self.pub_stiff.publish(ms)
        mt = _layout(Float64MultiArray(), self.n)
        mt.data = np.nan_to_num(self.temperature, nan=self.params.ambient).tolist()
        self.pub_temp.publish(mt)

        self.pub_coll.publish(Bool(data=self._collides()))

        mr = self.params.marker_rate_hz
        t = now.nanoseconds * 1e-9
        if mr > 0 and (t - self._last_markers >= 1.0 / mr or t < self._last_markers):
            self._last_markers = t
            self.pub_markers.publish(self._markers(stamp, frame))

    def _collides(self) -> bool:
        if _collision is None or self.obstacles.shape[0] == 0:
            return False
        try:
            return bool(_collision.in_collision(self.eq.plate_poses, self.obstacles,
                                                self.params.clearance))
        except Exception as e:  # pragma: no cover - defensive
            self.warn_throttled('collision/error', f'collision check failed: {e}')
            return False

    def _segments(self):
        if _collision is not None:
            p0, p1 = _collision.arm_segments(self.eq.plate_poses)
            return p0, p1
        # fallback: plate centres only
        c = self.eq.plate_poses[:, :3, 3]
        return c[:-1], c[1:]

    def _markers(self, stamp, frame) -> MarkerArray:
        out = MarkerArray()
        if self._markers_delete_all:
            d = Marker()
            d.header.stamp, d.header.frame_id = stamp, frame
            d.action = Marker.DELETEALL
            out.markers.append(d)
            self._markers_delete_all = False

        def base(ns, mid, mtype, rgba):
            m = Marker()
            m.header.stamp, m.header.frame_id = stamp, frame
            m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
            m.pose.orientation.w = 1.0
            m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
            m.frame_locked = True
            return m

        p0, p1 = self._segments()
        n_links = 6 * self.n if p0.shape[0] >= 6 * self.n else p0.shape[0]

        def lines(m, a, b):
            pts = []
            for u, v in zip(a, b):
                pts.append(Point(x=float(u[0]) * MM, y=float(u[1]) * MM, z=float(u[2]) * MM))
                pts.append(Point(x=float(v[0]) * MM, y=float(v[1]) * MM, z=float(v[2]) * MM))
            m.points = pts
            return m

        links = base('links', 0, Marker.LINE_LIST, (0.9, 0.6, 0.1, 1.0))
        links.scale.x = 0.002  # 2 mm line width (link diameter)
        out.markers.append(lines(links, p0[:n_links], p1[:n_links]))
        if p0.shape[0] > n_links:
            plates = base('plates', 0, Marker.LINE_LIST, (0.3, 0.5, 0.9, 1.0))
            plates.scale.x = 0.0015
            out.markers.append(lines(plates, p0[n_links:], p1[n_links:]))
        for i, (x0, ylo, yhi, zlo, zhi) in enumerate(self.obstacles):
            m = base('obstacles', i, Marker.CUBE, (0.8, 0.1, 0.1, 0.5))
            m.pose.position.x = float(x0) * MM
            m.pose.position.y = float(ylo + yhi) * 0.5 * MM
            m.pose.position.z = float(zlo + zhi) * 0.5 * MM
            m.scale.x = 0.0005
            m.scale.y = max(float(yhi - ylo) * MM, 1e-4)
            m.scale.z = max(float(zhi - zlo) * MM, 1e-4)
            out.markers.append(m)
        if self.goal_mm is not None:
            g = base('goal', 0, Marker.SPHERE, (0.1, 0.8, 0.2, 0.8))
            g.pose.position.x, g.pose.position.y, g.pose.position.z = \
                (float(v) * MM for v in self.goal_mm)
            g.scale.x = g.scale.y = g.scale.z = 0.005
            out.markers.append(g)
        return out


def main(args=None):
    return run_node(SimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
