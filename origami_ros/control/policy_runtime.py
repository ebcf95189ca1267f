"""Everything ``policy_node`` decides, without rclpy: :class:`PolicyRuntime`.

The node parses its messages into model units (mm, s) and hands them, with their receive
times, to one :class:`PolicyRuntime`; the runtime owns the checkpoint's policy, the
:class:`~origami_ros.control.policy_controller.PolicyController` (one episode), the any-goal
:class:`~origami_ros.control.goal_session.GoalSession`, the command guard
(:class:`~origami_ros.guard.loader.GuardLoader`) and the scene check, and says what to publish
and log through an outlet (:class:`~origami_ros.control.goal_session.Outlet` and
:class:`RuntimeOutlet`). Behaviour: ``docs/policy_node.md``.
"""
from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np

from origami_ros.control.design_file import open_policy_checkpoint
from origami_ros.control.goal_session import GoalSession, Outlet, SessionSettings
from origami_ros.control.policy_controller import Phase, PolicyController
from origami_ros.control.scene_change import SceneCheck
from origami_ros.envs.scene import SceneError, load_scene
from origami_ros.envs.tasks import build_observation
from origami_ros.guard.loader import GuardLoader
from origami_ros.model.params import ModelParams
from origami_ros.node_support.process import StartupError
from origami_ros.units import MM

__all__ = ['PolicyRuntime', 'RuntimeOutlet', 'load_controller_arm']

#: episode ends that are not an abort
COMPLETED = ('arrived', 'max_steps', 'collision')


class RuntimeOutlet(Outlet, Protocol):
    """What the runtime publishes and logs besides the session's (:class:`Outlet`)."""

    def status(self, text: str) -> None:
        """Publish the node's ``~/status`` text."""

    def info_throttled(self, text: str, period: float) -> None:
        """An info line at most every ``period`` s (its own call site)."""

    def topic(self, name: str) -> str:
        """A relative topic name resolved in the node's namespace."""


def load_controller_arm(path: str, n_modules: int) -> object:
    """The controller's arm file (``arm_config``: ``calibration.control.ControllerArm``), or None.

    Raises:
        StartupError: the file is unreadable or for another number of modules.
    """
    if not path:
        return None
    from origami_ros.calibration.control import ControllerArm  # noqa: PLC0415
    try:
        return ControllerArm.load(path, n_modules)
    except (OSError, ValueError) as e:
        raise StartupError(f'policy_node: {e}') from None


class PolicyRuntime:
    """One policy node's decisions (module docstring).

    Args:
        params: the node's typed parameters (``config/params/policy_node.yaml``).
        outlet: what it publishes and logs through.
        warn_throttled: the node's rate-limited logger
            (:class:`~origami_ros.node_support.throttled_log.ThrottledLogger`).
        policy: a policy with ``act(obs)`` (default: loaded from the checkpoint).

    Raises:
        StartupError: a missing checkpoint, one for another arm, a refused scene file.
    """

    def __init__(self, params: Any, outlet: RuntimeOutlet, warn_throttled: Any,
                 policy: Any = None):
        self.params, self.out, self.warn_throttled = params, outlet, warn_throttled
        p = params
        self.n = p.n_modules
        self.checkpoint, self.design, self.task, hint_n = open_policy_checkpoint(p.checkpoint,
                                                                                 self.n)
        self.any_goal = bool(self.design.get('any_goal'))
        self.policy, self.policy_kind = policy, 'given'
        if policy is None:
            # the numpy export (no torch) when it is current, else SB3 with a warning
            from origami_ros.coopt.numpy_policy import load_inference_policy  # noqa: PLC0415
            try:
                self.policy, self.policy_kind = load_inference_policy(
                    self.checkpoint, n_modules=self.n, warn=lambda t: outlet.log('warning', t))
            except (OSError, ValueError) as e:
                raise StartupError(f'parameter checkpoint = {self.checkpoint} refused: '
                                   f'{e}') from None
        self.ctrl_arm = load_controller_arm(p.arm_config, self.n)   # or None: the nominal arm
        self.base_task, self.scene, self.session = self.task, None, None
        self.scene_check = SceneCheck(self.n)
        if p.scene_file:
            try:
                self.use_scene(load_scene(p.scene_file))
            except SceneError as e:
                raise StartupError(f'parameter scene_file = {p.scene_file} refused: {e}') from None
        mp = ModelParams.from_config()
        self.b_ini, self.model_d_max_mm = mp.b_ini, float(mp.d_max)
        self.hint = np.zeros(hint_n)
        self.ctl = PolicyController(
            act=self._act, build_obs=self._any_goal_obs if self.any_goal else build_observation,
            n_modules=self.n, goal_mm=self.goal_from_params(), b_ini=self.b_ini,
            action_max_mm=float(self.task.action_max_mm), guard=None,   # start_guard, below
            arrive_mm=float(self.task.success_mm), **self.controller_settings())
        self.ready, self.arm_fault = False, ''
        self.inference_times: list[float] = []
        self.done_announced, self._status_text = False, ''
        self.last_sent_mm: np.ndarray | None = None
        self.commands_sent = 0          # tendon commands published
        self._guard_warm: GuardLoader | None = None

    def goal_from_params(self) -> np.ndarray:
        """The ``goal`` parameter (m) in mm, or the task's goal when it is empty."""
        g = self.params.goal
        return np.asarray(g, float) / MM if g else np.asarray(self.task.goal, float)

    def start_session(self) -> None:
        """The any-goal session (any-goal checkpoints; the planner's kernels load lazily)."""
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy
        # the planner's model (used by its thread only): the controller's arm file if given
        model = self.arm_model() or ForwardModel(n_modules=self.n)
        o = self.out
        # the session's commands and policy steps go through this runtime (counted, guarded)
        outlet = SimpleNamespace(command=self.send, target=o.target, goal_status=o.goal_status,
                                 episode_done=o.episode_done, policy_step=self.policy_step,
                                 log=o.log, warn_throttled=self.warn_throttled)
        self.session = GoalSession(self.ctl, self.task, self.n, model, outlet,
                                   self.session_settings(), self.hint)
        self.session.scene = self.scene

    def arm_model(self) -> Any:
        """The controller's model from ``arm_config``, or None (the nominal one)."""
        return None if self.ctrl_arm is None else self.ctrl_arm.model()

    def _any_goal_obs(self, *a: Any) -> np.ndarray:
        """The any-goal observation: the paper's entries and the plan hint."""
        from origami_ros.envs.goals import relative_hint  # noqa: PLC0415 - any goal only
        return np.concatenate([build_observation(*a), relative_hint(self.hint, a[0])])

    # settings ---------------------------------------------------------------------------
    def controller_settings(self) -> dict:
        """The controller's settings from the parameters (mm, s)."""
        p = self.params
        m = p.max_steps
        return {
            # the step limit: at most the task's action_max (a full action)
            'step_limit_mm': min(p.step_limit / MM, float(self.task.action_max_mm)),
            # the displacement range: the parameter, or the model's d_max when it is 0
            'd_max_mm': p.d_max / MM if p.d_max > 0 else float(self.model_d_max_mm),
            'max_steps': int(self.task.max_steps) if m == 0 else (0 if m < 0 else m),
            'input_timeout': p.input_timeout, 'wait_updates': p.wait_state_updates,
            'stop_on_collision': p.stop_on_collision,
            'resync_tolerance_mm': p.resync_tolerance / MM,
            'unapplied_timeout': p.unapplied_timeout, 'arrive_steps': p.arrival_hold_steps}

    def session_settings(self) -> SessionSettings:
        """The any-goal session's settings from the parameters."""
        c, p = self.controller_settings(), self.params
        return SessionSettings(
            step_limit_mm=c['step_limit_mm'], d_max_mm=c['d_max_mm'],
            release_tol_mm=p.release_tolerance / MM, unapplied_timeout=p.unapplied_timeout,
            input_timeout=p.input_timeout, resync_tolerance_mm=c['resync_tolerance_mm'],
            stiffness_tolerance=p.stiffness_tolerance, planner_time_limit=p.planner_time_limit)

    def params_changed(self, names: list[str]) -> None:
        """Apply changed parameters (the node has replaced ``params``)."""
        if 'goal' in names:
            goal_mm = self.goal_from_params()
            if self.session is not None:     # as a /goal_pose goal: plan, release, heat, drive
                self.session.start_goal(goal_mm)
            else:
                self.ctl.set_goal(goal_mm)
        for k, v in self.controller_settings().items():
            setattr(self.ctl, k, v)
        if self.session is not None:
            self.session.configure(self.session_settings())

    # inputs -----------------------------------------------------------------------------
    def on_joint_states(self, fold_angles: np.ndarray, applied_mm: np.ndarray,
                        t: float) -> None:
        """A state: the fold angles and the command the arm applies (mm), received at t."""
        self.ctl.set_applied(applied_mm, t)        # the command that produced this state
        if self.session is not None:
            self.session.flow.set_applied(applied_mm, t)   # its release's unapplied_timeout
        self.ctl.set_joint_states(fold_angles, t)

    def on_ready(self, ready: bool) -> None:
        """``/stiffness_ready``."""
        if ready != self.ready:
            self.out.log('info', f'{self.out.topic("stiffness_ready")} = {str(ready).lower()}')
        self.ready = ready
        if self.session is not None:
            self.session.on_ready(ready)

    def on_goal(self, goal_mm: np.ndarray) -> None:
        """A goal on ``/goal_pose`` (mm)."""
        if self.session is not None:
            self.session.start_goal(goal_mm)
            return
        self.ctl.set_goal(goal_mm)
        self.out.log('info', f'new goal {np.round(goal_mm * MM, 4).tolist()} m from '
                             f'{self.out.topic("goal_pose")}')

    def on_arm_fault(self, text: str) -> None:
        """The arm latched a fault (safe state): end the episode, release nothing, say why."""
        if not text or text == self.arm_fault:
            self.arm_fault = text
            return
        self.arm_fault = text
        reason = f'arm fault: {text}'
        if not self.ctl.done:          # (an episode already ending, e.g. on stiffness_ready
            self.ctl.finish(reason)    # lost in the same instant, still gets the fault named)
        self.out.goal_status({'status': 'done', 'reason': reason, 'aborted': True,
                              'success': False, 'steps': self.ctl.steps,
                              'fault': text.split(':', 1)[0]})
        self.out.log('error', f'episode ended: {reason}')
        if not self.any_goal and not self.done_announced:
            self._episode_done()
        self.publish_status()

    def restart(self) -> tuple[bool, str]:
        """``~/restart``: a new episode from D = 0; ``(accepted, message)``."""
        if self.any_goal:                # an episode starts with a goal (plan, release, heat)
            msg = 'any-goal mode: send a goal on goal_pose'
            self.out.log('warning', f'~/restart refused: {msg}')
            return False, msg
        self.ctl.reset()
        self.done_announced = False
        self.out.episode_done(False)
        self.publish_status()
        msg = 'new episode from D = 0 (the tendons are released first)'
        self.out.log('info', msg)
        return True, msg

    # scenes -----------------------------------------------------------------------------
    def use_scene(self, scene: Any) -> None:
        """Plan and guard around ``scene`` from now on."""
        from origami_ros.design.scene_plan import spec_with_scene  # noqa: PLC0415 - lazy
        self.scene = scene
        self.task = spec_with_scene(self.base_task, scene)
        if self.session is not None:
            self.session.task, self.session.scene = self.task, scene

    def on_scene(self, scene: Any, error: str = '') -> None:
        """A scene on ``/scene`` (or why it could not be read: ``error``)."""
        if error:
            return self._scene_refused(error)
        if SceneCheck.same_obstacles(scene, self.task.obstacles):
            return None                                 # the obstacles we already avoid
        why = self.scene_check.why_refused(scene, self.ctl.inputs.get('applied'),
                                           self.ctl.inputs.get('vsj_stiffness'))
        if why:
            return self._scene_refused(why)
        self.use_scene(scene)
        if self.params.command_guard:
            # rebuilt on the new boxes (in its thread); the node holds until it is loaded
            self.start_guard()
        self.out.log('info', f'new scene: {len(scene)} box(es); the planner and the guard '
                             f'avoid them now')
        if self.session is not None:
            self.session.replan_in_scene(len(scene))
        elif not self.ctl.done:
            self.ctl.finish('scene_changed', release=True)
        return None

    def _scene_refused(self, why: str) -> None:
        self.out.log('warning', f'new scene refused: {why}; the obstacles stay as they were')
        if self.session is not None:
            self.session.status('scene_refused', reason=why)

    # the guard --------------------------------------------------------------------------
    def start_guard(self) -> None:
        """Build the command guard (parameter ``command_guard``) in a thread, after start-up.

        Its kernels load while the node already answers, not before its ready line nor inside
        a policy tick; no policy step runs before it is there (:meth:`guard_loaded`).
        """
        self._guard_warm = None
        if self.params.command_guard:
            self._guard_warm = GuardLoader(
                self.task.obstacles, self.n, self.ctl.step_limit_mm, self.ctl.d_max_mm,
                self.arm_model())

    def guard_loaded(self) -> bool:
        """Whether the command guard can filter (its kernels loaded); logs the outcome once."""
        f = self._guard_warm
        if f is None:
            return True
        if not f.done():
            # (ThrottledLogger: it decides before calling rclpy's logger, whose every call,
            # throttled or not, inspects the caller's source: at 10 Hz that starves the thread)
            self.warn_throttled.info('guard/wait', 'waiting for the command guard (loading its '
                                                   'model kernels)', period=10.0)
            return False
        try:
            self.ctl.guard, dt = f.result()
        except Exception as e:  # never command unguarded: hold, and say why
            self.warn_throttled.error('guard/failed', f'the command guard failed to load: {e}; '
                                                      f'nothing is sent')
            return False
        self._guard_warm = None
        self.out.log('info', f'command guard loaded ({dt:.1f} s after the ready line)')
        return True

    # the step ---------------------------------------------------------------------------
    def _act(self, obs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        if self.session is not None:     # a scene: the model-based closed loop (docs/scenes.md)
            a = self.session.follow_action(obs, self.task.action_max_mm)
            if a is not None:
                return a
        a = self.policy.act(obs)
        self.inference_times.append(time.perf_counter() - t0)
        if len(self.inference_times) > 10000:
            del self.inference_times[:5000]
        return a

    def send(self, cmd_mm: np.ndarray) -> None:
        """A command (mm, (3,)), clipped to ``[0, d_max]``, to the outlet."""
        c = np.clip(np.asarray(cmd_mm, float), 0.0, self.ctl.d_max_mm)
        self.last_sent_mm = c.copy()
        self.commands_sent += 1
        self.out.command(c)

    def publish_status(self) -> None:
        """``~/status`` when it changed."""
        st = self.ctl.status()
        if st != self._status_text:
            self._status_text = st
            self.out.status(st)

    def tick(self, now: float) -> None:
        """One timer period."""
        if self.session is not None:
            try:
                self.session.tick(now, self.ready, self.last_sent_mm)
            except (ValueError, FloatingPointError, RuntimeError) as e:  # never die in the loop
                self.warn_throttled('tick/error', f'any-goal step failed: {e}; holding')
        else:
            self.policy_step(now)
            if self.ctl.done and not self.done_announced:
                self._episode_done()
        self.publish_status()

    def policy_step(self, now: float) -> None:
        """One step of the controller, and what it decides sent and logged."""
        if not self.guard_loaded():
            return
        try:
            d = self.ctl.tick(now, self.ready)
        except (ValueError, FloatingPointError, RuntimeError) as e:  # never die in the loop
            self.warn_throttled('tick/error', f'policy step failed: {e}; holding')
            return
        if self.ctl.command_unapplied:
            self.warn_throttled('unapplied', self.ctl.command_unapplied)
        if d.kind == 'wait_ready':
            self.out.info_throttled('waiting for stiffness_ready before commanding', 5.0)
        elif d.kind == 'hold':
            if self.ctl.phase == Phase.WAIT_READY and self.commands_sent == 0:
                # a normal start: the arm's first states are not there yet (not a warning)
                self.warn_throttled.info('hold/start', f'waiting for the arm (nothing sent '
                                                       f'yet): {d.reason}', period=5.0)
            else:
                self.warn_throttled('hold', f'holding (nothing sent): {d.reason}')
        elif d.kind == 'resend':      # the arm has not applied it (control/resync.py): once more
            self.out.log('warning', d.reason)
            self.send(d.command_mm)
        elif d.kind == 'release':
            self.send(d.command_mm)
            self.warn_throttled.info('release', f'releasing the tendons: {d.reason}')
        elif d.kind == 'command':
            self._warn_clamped(d.clamped)
            self.send(d.command_mm)

    def _warn_clamped(self, clamped: str) -> None:
        # Clamping at 0 / d_max is what the training environment does (not worth a warning
        # unless d_max was lowered); the step limit only bites when set below action_max.
        if 'step' in clamped or 'measured' in clamped:
            self.warn_throttled('clamped/step', f'command clamped to the step limit '
                                                f'{self.ctl.step_limit_mm * MM:g} m')
        if 'range' in clamped and self.ctl.d_max_mm < self.model_d_max_mm:
            self.warn_throttled('clamped/range', f'command clamped to [0, '
                                                 f'{self.ctl.d_max_mm * MM:g}] m')

    def _episode_done(self) -> None:
        self.done_announced = True
        self.out.episode_done(True)
        c = self.ctl
        dist = c.distance_mm()
        inf = np.asarray(self.inference_times[-c.steps:] or [math.nan]) * 1e3
        self.out.log('info' if c.done_reason in COMPLETED else 'warning',   # else: aborted
                     f'episode done ({c.done_reason}) after {c.steps} steps; last command '
                     f'{np.round(c.d_cmd * MM, 5).tolist()} m; tip-goal distance before the '
                     f'last step {dist if dist is None else round(dist, 2)} mm; inference '
                     f'median {float(np.median(inf)):.2f} ms')

    def shutdown(self) -> None:
        """Stop the planner thread (a running plan finishes within its time limit)."""
        if self.session is not None:
            self.session.shutdown()

