"""``policy_node``: the co-optimised PPO policy on the tendons (``docs/spec/ros.md``).

Loads a checkpoint directory (policy, normalisation statistics, design, configuration; the
policy from its numpy export ``policy_numpy.npz`` when that is current, so the node runs without
torch, :mod:`origami_ros.coopt.numpy_policy`; else SB3 with a warning), checks
at start-up that it was trained for this arm (``n_modules``, observation size; a mismatch is a
one-line ``[ERROR]`` and exit status 2), then at ``rate_hz`` runs the policy deterministically
and publishes absolute tendon displacements. The decision logic, including the
re-synchronisation rule, is :class:`origami_ros.control.policy_controller.PolicyController`
(ROS-free, unit-tested); this module is the glue.

One episode, mirroring the offline evaluation (``origami-eval`` / ``ReachCore``): the commanded
displacements start at 0 (straight arm) and every step adds ``action * action_max`` (5 mm for the
shipped tasks), clamped to ``step_limit`` and to ``[0, d_max]``. The observation uses the node's
own commanded displacements, ``/vsj_stiffness``, the chords of the fold angles in
``/joint_states`` (``b = b_ini cos(gamma/2)``), the goal and the tip position of ``/tip_pose``.
A step waits until the arm has reported ``wait_state_updates`` states since the previous command
(so every step sees the equilibrium of the previous command, like the environment). The episode
ends on arrival (``arrived``: the tip within the task's ``success_mm`` in the states of
``arrival_hold_steps`` consecutive commands, ``docs/goals.md``), after ``max_steps`` steps, or
on a collision (with ``stop_on_collision``): the node publishes ``/episode_done`` = true and
commands nothing more until ``~/restart``. Start-up ends with one ``...; ready`` line.

Safety (re-synchronisation, :mod:`origami_ros.control.resync`): no command is ever more than
``step_limit`` per tendon from the arm's applied command (``tendon_<k>_command`` in
``/joint_states``). When the
arm's state jumps (a reset, a restarted simulator, another publisher; every ``/joint_states`` of
the episode is checked, so a jump the arm came back from counts too) or ``/stiffness_ready``
turns false mid-episode, the episode ends (``/episode_done`` true, the reason on ``~/status``)
and the tendons are released ``step_limit`` per step. A policy node that starts (or restarts) on
a loaded arm releases it before its first episode. A command the arm does not apply (refused, e.g.
``sim_node``'s ``max_command_step`` below ``step_limit``, or lost), while ``/joint_states`` keep
coming, is named in a warning after 25 states, re-sent once after ``unapplied_timeout`` s (only if
still within ``step_limit`` of the applied command), and ``unapplied_timeout`` s after that the
episode ends (``/episode_done`` true, ``~/status`` ``done: command_unapplied: ...``) and the node
holds: it sends nothing, not even a release, until ``~/restart`` (any goal: the next goal), whose
episode starts by releasing the tendons under the same rule.

With ``command_guard`` (default true) every policy command first goes through the command guard
(:mod:`origami_ros.guard`, settings in ``config/safety_shield.yaml``): a shield that
predicts the arm for the command on the nominal model and shrinks or holds a step that would break
the clearance margin, and a terminal corrector that servos on the measured tip error near the goal;
the offline evaluations run the same code (``origami-eval``, ``origami-reach``; ``--no-guard``
there for the policy alone).

Subscriptions (reliable, volatile, depth 10 unless noted; relative names):

===========================  ==========================  ==========================================
``/joint_states``            sensor_msgs/JointState      ``vsj_<module>_<face>`` fold angles (rad),
                                                         ``tendon_<k>_command`` the command the arm
                                                         applies (m); names matched, order free
``/vsj_stiffness``           std_msgs/Float64MultiArray  3N stiffnesses (model units); with
                                                         ``arm_config`` ``/vsj_temperature`` (°C)
                                                         through the file's curve instead
``/tip_pose``                geometry_msgs/PoseStamped   tip position (m)
``/collision``               std_msgs/Bool               ends the episode (stop_on_collision)
``/stiffness_ready``         std_msgs/Bool               reliable, **transient-local**: no episode
                                                         before it is true
``/goal_pose``               geometry_msgs/PoseStamped   new goal (position, m; frame ``frame_id``
                                                         or empty); overrides the ``goal``
                                                         parameter
===========================  ==========================  ==========================================

Publications: ``/tendon_command`` (std_msgs/Float64MultiArray, 3 absolute displacements, m, in
``[0, d_max]``), ``/episode_done`` (std_msgs/Bool, reliable, transient-local: false while an
episode runs, true once it is over), ``~/status`` (std_msgs/String, transient-local: the phase,
``wait_ready``, ``releasing``, ``running`` or ``done``, and why an episode ended). Service
``~/restart`` (std_srvs/Trigger): a new episode from D = 0 (after releasing the tendons);
refused in any-goal mode (an episode there starts with a goal on ``/goal_pose``).

Any goal (a checkpoint whose design.json has ``any_goal``, ``checkpoints/<task>/any_goal``): a goal
on ``/goal_pose`` (or the ``goal`` parameter, at start-up or changed at run time) first meets the
goal rule of ``docs/goals.md`` (:mod:`origami_ros.design.goal_rules`): outside the workspace it is
refused at once (``refused``, ``reason`` ``outside_workspace``, with the closest reachable point
known; nothing planned), outside the task's goal region it is warned about and served; then it
reconfigures the arm in the order of :mod:`origami_ros.control.goal_flow`: the planner runs in
a worker thread (the
node's callbacks keep running; the arm holds its last command), an infeasible goal is refused with
a warning naming the closest reachable point and the arm is left as it is; otherwise the tendons
are released (commanded to 0 in steps of at most ``step_limit`` from the applied command, until
every tendon's applied command is within ``release_tolerance`` of 0), the plan's stiffness goes to
the scheduler on ``/target_stiffness``, the node waits for ``/stiffness_ready`` to drop and return,
and the any-goal policy drives a new episode (goal, measured stiffness and the plan hint in its
observation). A new goal pre-empts the running one in the same order. Every phase change and the
outcome are published as JSON on ``/goal_status`` (std_msgs/String, reliable, transient-local,
depth 10): ``{"goal_id", "goal_mm", "status": planning | refused | releasing | heating | driving |
done, ...}``; ``done`` carries ``final_tip_mm``, ``final_distance_mm``, ``collided``, ``success``,
``steps``, ``stiffness``, ``plan_s``, ``reason`` (the controller's ``done_reason``) and ``aborted``
(true unless it is ``arrived``, ``max_steps`` or ``collision``: the arm jumped, e.g. a
``/reset``, or
``/stiffness_ready`` was lost; published once the tendons are released, ``success`` false);
``refused`` carries ``closest_tip_mm`` and ``closest_distance_mm``; ``releasing`` carries
``plan_s``, ``stiffness``, ``scenario_score`` and ``rated_robust`` (false: the planner rates the
goal fragile, a real arm a little off the design may miss it, and the node warns).
``/episode_done`` turns true with ``done``.

Scene (``docs/scenes.md``): the planner and the guard avoid the checkpoint task's walls, or the
boxes of the scene file ``scene_file``, or the last scene on ``/scene`` (visualization_msgs/
MarkerArray of ``CUBE`` markers, reliable, transient-local). A new scene in which the arm (the
model at the applied command and the measured stiffness) already comes closer than the 1 mm
clearance to a box is refused with the reason (a warning, and ``/goal_status`` ``{"status":
"scene_refused", "reason"}``); otherwise it replaces the obstacles (``{"status": "scene",
"n_boxes"}``), and a running episode ends: the arm holds its last command (clear of the new
boxes), and with a goal active (any goal) that goal is planned again in the new scene and served
in the reconfiguration order (plan, release, heat, drive); a goal no design reaches there is
refused and the arm stays where it is. A fixed-goal episode ends with its tendons released.
In a scene the driving step is the model-based closed loop: the plan's tendon path proposed step
by step, every command through the command guard (shield on the scene's boxes, corrector on the
measured tip), instead of the any-goal policy, which was trained on its task's walls and does
not see the boxes (``docs/decisions.md``, "Unseen scenes"; ``docs/scenes.md``, "Results").

Holding: when an input is missing or older than ``input_timeout`` the node sends nothing (the arm
keeps its last command) and does not step, with a rate-limited warning naming the stale input.
Bad input (wrong length, NaN, infinity, wrong frame, missing joints) is dropped with a
rate-limited warning; the input then goes stale.
"""
from __future__ import annotations

import json
import math
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.logging import LoggingSeverity
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.control.design_file import check_checkpoint_arm, read_checkpoint_design
from origami_ros.control.joint_state import parse_applied_command, parse_joint_states
from origami_ros.control.policy_controller import Phase, PolicyController
from origami_ros.envs.collision import box_arrays
from origami_ros.envs.scene import SceneError, load_scene, start_collision
from origami_ros.envs.tasks import build_observation, load_task, observation_size
from origami_ros.locate import default_checkpoint
from origami_ros.model.params import ModelParams
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.validation import validate_array
from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED, OrigamiNode, run_node
from origami_ros.nodes.scene_topic import QOS_SCENE, scene_from_marker_array
from origami_ros.units import MM

#: /goal_status: reliable, transient-local, depth 10 (a late subscriber sees the recent history)
QOS_STATUS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PolicyNode(OrigamiNode):
    """See the module docstring.

    Args:
        policy: a policy object with ``act(obs)`` (default: loaded from the checkpoint).
        **kwargs: passed to ``rclpy.node.Node``.

    Raises:
        StartupError: a refused parameter, a missing checkpoint, one for another arm.
    """

    NODE_NAME = 'policy_node'

    def __init__(self, policy=None, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.params
        self.n = p.n_modules
        ckpt = p.checkpoint
        if not ckpt:
            found = default_checkpoint('one_obstacle', 'coopt')
            if found is None:
                raise StartupError('parameter checkpoint is empty and the shipped checkpoint '
                                   'checkpoints/one_obstacle/coopt was not found; give '
                                   '-p checkpoint:=<directory>')
            ckpt = str(found)
        self.checkpoint = ckpt
        try:
            design = read_checkpoint_design(ckpt)
            self.any_goal = bool(design.get('any_goal'))
            hint_n = int(design.get('hint_size', 0)) if self.any_goal else 0
            check_checkpoint_arm(design, self.n, observation_size(self.n) + hint_n, ckpt)
        except (OSError, ValueError) as e:
            raise StartupError(f'parameter checkpoint = {ckpt} refused: {e}') from None
        try:
            self.task = load_task(design['task'], self.n)
        except (ValueError, KeyError) as e:
            raise StartupError(f'checkpoint {ckpt}: task {design.get("task")!r}: {e}') from None
        self.policy_kind = 'given'
        if policy is None:
            # the numpy export (no torch) when it is current, else SB3 with a warning
            from origami_ros.coopt.numpy_policy import load_inference_policy  # noqa: PLC0415
            try:
                policy, self.policy_kind = load_inference_policy(
                    ckpt, n_modules=self.n, warn=self.get_logger().warning)
            except (OSError, ValueError) as e:
                raise StartupError(f'parameter checkpoint = {ckpt} refused: {e}') from None
        self.policy = policy
        self.design = design
        self.base_task, self.scene = self.task, None
        self._ctrl_arm = self._load_arm()   # arm_config: the controller's arm file, or None
        self._follow = None             # (tendon path, step) while the plan is followed
        if p.scene_file:
            try:
                self._use_scene(load_scene(p.scene_file))
            except SceneError as e:
                raise StartupError(f'parameter scene_file = {p.scene_file} refused: {e}') from None

        mp = ModelParams.from_config()
        self.b_ini, self.model_d_max_mm = mp.b_ini, float(mp.d_max)
        goal_mm = np.asarray(p.goal, float) / MM if p.goal else np.asarray(self.task.goal, float)
        build_obs = build_observation
        if self.any_goal:
            self.hint = np.zeros(hint_n)

            from origami_ros.envs.goals import relative_hint  # noqa: PLC0415 - any goal only

            def build_obs(*a):   # the any-goal observation: the paper's entries + plan hint
                return np.concatenate([build_observation(*a), relative_hint(self.hint, a[0])])
        self.ctl = PolicyController(
            act=self._act, build_obs=build_obs, n_modules=self.n, goal_mm=goal_mm,
            b_ini=self.b_ini, action_max_mm=float(self.task.action_max_mm),
            step_limit_mm=self._step_limit_mm(), d_max_mm=self._d_max_mm(),
            max_steps=self._max_steps(), input_timeout=p.input_timeout,
            wait_updates=p.wait_state_updates, stop_on_collision=p.stop_on_collision,
            resync_tolerance_mm=p.resync_tolerance / MM,
            unapplied_timeout=p.unapplied_timeout, guard=None,    # _start_guard, below
            arrive_steps=p.arrival_hold_steps, arrive_mm=float(self.task.success_mm))
        self.ready = False
        self.inference_times: list[float] = []
        self._done_announced = False
        self._ctl_done_at: float | None = None     # when the any-goal episode's controller ended
        self._status_text = ''

        q = QOS_DEFAULT
        self.pub_cmd = self.create_publisher(Float64MultiArray, 'tendon_command', q)
        self.pub_done = self.create_publisher(Bool, 'episode_done', QOS_LATCHED)
        self.pub_status = self.create_publisher(String, '~/status', QOS_LATCHED)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, q)
        self.create_subscription(Float64MultiArray, 'vsj_stiffness' if self._ctrl_arm is None
                                 else 'vsj_temperature', self._on_stiffness, q)
        self.create_subscription(PoseStamped, 'tip_pose', self._on_tip, q)
        self.create_subscription(Bool, 'collision', self._on_collision, q)
        self.create_subscription(Bool, 'stiffness_ready', self._on_ready, QOS_LATCHED)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, q)
        self.create_subscription(MarkerArray, 'scene', self._on_scene, QOS_SCENE)
        self.create_service(Trigger, '~/restart', self._on_restart)
        # an arm backend's latched fault (docs/arm_contract.md) ends the episode where it is
        self.create_subscription(String, 'arm_fault', self._on_arm_fault, QOS_LATCHED)
        self.arm_fault = ''
        self.pub_done.publish(Bool(data=False))
        self._last_sent_mm: np.ndarray | None = None
        self.commands_sent = 0          # tendon commands published (numbered in debug logs)
        if self.any_goal:
            self._setup_any_goal()
        self._publish_status()
        self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        self.params_ready()
        g = np.round(self.ctl.goal_mm * MM, 4).tolist()
        self.get_logger().info(
            f'policy_node: checkpoint {ckpt} (task {design["task"]}, {self.n} modules, '
            f'obs {design["obs_size"]}), goal {g} m, {p.rate_hz:g} Hz, '
            f'{self.ctl.max_steps} steps per episode, policy {self.policy_kind}; '
            + ('any goal: waiting for /goal_pose' if self.any_goal else
               f'waiting for {self.resolve_topic_name("stiffness_ready")}') + '; ready')
        self._start_guard()
        if self.any_goal and p.goal:
            self._start_goal(goal_mm)

    # any goal -------------------------------------------------------------------------
    def _setup_any_goal(self) -> None:
        """Publishers, planner thread and flow of the any-goal reconfiguration."""
        # lazy: the planner (and its numba kernels) only for any-goal checkpoints
        from origami_ros.control.goal_flow import GoalFlow  # noqa: PLC0415
        from origami_ros.model import ForwardModel  # noqa: PLC0415
        self.flow = GoalFlow(step_limit_mm=self._step_limit_mm(),
                             release_tol_mm=self.params.release_tolerance / MM)
        self._flow_params()
        self.ctl.finish('no goal yet')
        self._done_announced = True
        self.pub_target = self.create_publisher(Float64MultiArray, 'target_stiffness',
                                                QOS_DEFAULT)
        self.pub_goal_status = self.create_publisher(String, 'goal_status', QOS_STATUS)
        # used by the planner thread only; the controller's arm file (arm_config) if given
        self._plan_model = self._arm_model() or ForwardModel(n_modules=self.n)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='planner')
        self._plans: dict = {}

    def _flow_params(self) -> None:
        """The controller's timer and rule parameters for the flow's release (control/resync)."""
        f, p = self.flow, self.params
        f.step_limit_mm, f.d_max_mm = self._step_limit_mm(), self._d_max_mm()
        f.unapplied_timeout, f.input_timeout = p.unapplied_timeout, p.input_timeout
        f.resync_tolerance_mm = p.resync_tolerance / MM

    def _status(self, status: str, **extra) -> None:
        msg = self.flow.status(status, **extra)
        self.pub_goal_status.publish(String(data=json.dumps(msg)))

    def _plan(self, goal_mm: np.ndarray):
        from origami_ros.design import plan_reach  # noqa: PLC0415 - lazy, see _setup_any_goal
        if self.scene is not None:       # warm starts for this scene (docs/scenes.md)
            from origami_ros.design.scene_plan import plan_in_scene  # noqa: PLC0415
            return plan_in_scene(goal_mm, self.task, seed=0,
                                 time_limit_s=float(self.params.planner_time_limit),
                                 model=self._plan_model)
        return plan_reach(goal_mm, self.task, n_modules=self.n, seed=0,
                          time_limit_s=float(self.params.planner_time_limit),
                          model=self._plan_model)

    # scene ------------------------------------------------------------------------------
    def _use_scene(self, scene) -> None:
        from origami_ros.design.scene_plan import spec_with_scene  # noqa: PLC0415 - lazy
        self.scene = scene
        self.task = spec_with_scene(self.base_task, scene)

    def _arm_collides_in(self, scene) -> str | None:
        """Why the arm, as the model predicts it now, cannot be in ``scene`` (or None)."""
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy
        if getattr(self, '_scene_model', None) is None:
            self._scene_model = ForwardModel(n_modules=self.n)
        m = self._scene_model
        applied = self.ctl.inputs.get('applied')
        S = self.ctl.inputs.get('vsj_stiffness')
        d = np.zeros(3) if applied is None else np.clip(np.asarray(applied, float), 0.0,
                                                         m.params.d_max)
        S = np.full(m.n_stiffness, 1.0) if S is None else np.clip(
            np.asarray(S, float), m.params.s_min, m.params.s_max)
        eq = m.solve(d, S)
        return start_collision(scene, eq.plate_poses, m.params.clearance)

    def _on_scene(self, msg: MarkerArray) -> None:
        try:
            scene = scene_from_marker_array(msg, source=self.resolve_topic_name('scene'))
        except SceneError as e:
            self._scene_refused(str(e))
            return
        new, old = box_arrays(scene), box_arrays(self.task.obstacles)
        if new.shape == old.shape and np.allclose(new, old, rtol=0.0, atol=1e-9):
            return                                      # the obstacles we already avoid
        why = self._arm_collides_in(scene)
        if why:
            self._scene_refused(why)
            return
        self._use_scene(scene)
        if self.params.command_guard:
            # rebuilt on the new boxes (in its thread); the node holds until it is loaded
            self._start_guard()
        self.get_logger().info(f'new scene: {len(scene)} box(es); the planner and the guard '
                               f'avoid them now')
        if self.any_goal:
            self._status('scene', n_boxes=len(scene))
            f = self.flow
            if f.phase in ('planning', 'releasing', 'heating', 'driving') \
                    and (f.goal_mm is not None or f.phase == 'planning'):
                goal = f.pending_goal if f.phase == 'planning' else f.goal_mm
                if f.phase == 'driving':
                    self.ctl.finish('scene_changed')
                    self._done_announced = True
                # the running goal ends here: a refused re-plan leaves the arm where it is
                f.phase = 'done'
                self.get_logger().info('the running goal is planned again in the new scene')
                self._start_goal(goal)
        elif not self.ctl.done:
            self.ctl.finish('scene_changed', release=True)

    def _scene_refused(self, why: str) -> None:
        self.get_logger().warning(f'new scene refused: {why}; the obstacles stay as they were')
        if self.any_goal:
            self._status('scene_refused', reason=why)

    def _start_goal(self, goal_mm) -> None:
        from origami_ros.design.goal_rules import check_run_time_goal  # noqa: PLC0415
        verdict = check_run_time_goal(goal_mm, self.task, fmt='m')
        if verdict.refused:             # outside the workspace: at once, nothing planned
            gid = self.flow.new_goal(goal_mm)
            self.flow.failed(gid)
            self.get_logger().warning(f'goal {gid}: {verdict.message}. The arm is left as it is.')
            self._status('refused', **verdict.fields())
            return
        if verdict.message:
            self.get_logger().warning(f'goal {self.flow.goal_id + 1}: {verdict.message}')
        self._verdict_fields = verdict.fields()
        gid = self.flow.new_goal(goal_mm)
        self._plans[gid] = (np.asarray(goal_mm, float), self._pool.submit(self._plan, goal_mm))
        self.get_logger().info(f'goal {gid}: {np.round(np.asarray(goal_mm) * MM, 4).tolist()} m; '
                               f'planning a design for it')
        self._status('planning', **self._verdict_fields)

    def _collect_plans(self) -> None:
        for gid, (goal_mm, fut) in list(self._plans.items()):
            if not fut.done():
                continue
            del self._plans[gid]
            try:
                plan = fut.result()
            except Exception as e:  # a planner error refuses the goal, never kills the node
                self.get_logger().error(f'goal {gid}: planner failed: {e}')
                if self.flow.failed(gid):
                    self._status('refused', error=str(e))
                continue
            outcome = self.flow.planned(gid, plan)
            if outcome == 'refused':
                c = np.round(plan.closest_tip * MM, 4).tolist()
                self.get_logger().warning(
                    f'goal {gid} {np.round(goal_mm * MM, 4).tolist()} m refused: no design '
                    f'reaches it (planner, {plan.solve_s:.2f} s); the closest reachable point '
                    f'found is {c} m, {plan.final_distance_mm:.1f} mm away. The arm is left '
                    f'as it is.')
                self._status('refused', **self.flow.planned_fields(outcome, plan))
            elif outcome == 'accepted':
                self.get_logger().info(
                    f'goal {gid}: plan found in {plan.solve_s:.2f} s (final distance '
                    f'{plan.final_distance_mm:.2f} mm); releasing the tendons')
                if not plan.rated_robust:
                    score = plan.stats.get('scenario_score')
                    self.get_logger().warning(
                        f'goal {gid} is rated fragile: on arms whose stiffness is off the '
                        f'design by up to ±10 % and ±0.05 the commands reach it on '
                        f'{"an unknown share" if score is None else f"{100 * score:.0f} %"} '
                        f'of them (planner scenario score); the real arm may miss it')
                self._status('releasing', **self.flow.planned_fields(outcome, plan))

    def _tick_any_goal(self, now: float) -> None:
        self._collect_plans()
        ph = self.flow.phase
        if ph == 'planning':
            pass                                    # hold: the arm keeps its last command
        elif ph == 'releasing':
            applied = self.ctl.inputs.get('applied')
            if applied is None or self.ctl.inputs.stale(now, self.params.input_timeout,
                                                        ('applied',)):
                self.warn_throttled('release/stale', 'releasing: no fresh /joint_states; '
                                                     'holding')
                return
            # from the command the arm applies (the re-synchronisation rule, control/resync.py)
            cmd, released = self.flow.release_command(applied, self._last_sent_mm)
            if cmd is None:             # the arm did not apply the release: given up, holding
                out = self.flow.release_outcome(self.ctl.inputs.get('tip_pose'))
                self.get_logger().warning(f'goal {self.flow.goal_id}: {out["reason"]}')
                self._status('done', **out)
                return
            self._publish(cmd)
            if released:
                target = self.flow.target_to_send(self.ready)
                m = Float64MultiArray()
                m.data = [float(v) for v in target]
                self.pub_target.publish(m)
                self.get_logger().info(f'goal {self.flow.goal_id}: tendons released; new '
                                       f'stiffness sent to the scheduler; waiting for '
                                       f'stiffness_ready')
                self._status('heating')
        elif ph == 'heating':
            if self.flow.stiffness_ready(self.ready, self._target_met()):
                self._start_driving()
        elif ph == 'driving':
            self._tick_policy(now)
            # the outcome once the controller is DONE (an aborted episode: after its release,
            # from the applied command, has finished); after max_steps, once the arm has
            # reported the state of the last command, or input_timeout after it (an arm that
            # was reset or restarted meanwhile never reports it)
            if self.ctl.phase == Phase.DONE and not self._done_announced:
                if self._ctl_done_at is None:
                    self._ctl_done_at = now
                if self.flow.outcome_due(self.ctl.done_reason, self.ctl.last_command_acknowledged,
                                         now - self._ctl_done_at, self.params.input_timeout):
                    self._any_goal_done()

    def _start_driving(self) -> None:
        from origami_ros.envs.goals import plan_hint  # noqa: PLC0415 - lazy, see _setup_any_goal
        plan = self.flow.plan
        self.hint[:] = plan_hint(plan.tendon_path)
        # in a scene the plan's path is followed through the guard (the policy was trained on
        # its task's walls and does not see the boxes; docs/decisions.md "Unseen scenes")
        self._follow = (np.asarray(plan.tendon_path, float), 0) if self.scene is not None \
            else None
        self.ctl.reset()
        self.ctl.set_goal(self.flow.goal_mm)
        self._done_announced = False
        self._ctl_done_at = None
        self.pub_done.publish(Bool(data=False))
        self.get_logger().info(f'goal {self.flow.goal_id}: /stiffness_ready; the policy drives')
        self._status('driving')

    def _any_goal_done(self) -> None:
        self._done_announced = True
        c = self.ctl
        out = self.flow.outcome(c.inputs.get('tip_pose'), c.done_reason, c.collision, c.steps,
                                float(self.task.success_mm))
        self._status('done', **out)
        self.pub_done.publish(Bool(data=True))
        text = (f'goal {self.flow.goal_id}: episode done ({c.done_reason}) after {c.steps} '
                f'steps; final distance {out["final_distance_mm"]:.2f} mm, collided '
                f'{out["collided"]}, success {out["success"]}')
        if out['aborted']:       # (two call sites: rclpy refuses two severities at one)
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    # parameters -------------------------------------------------------------------------
    def check_params(self, params) -> str | None:
        """``d_max`` may not exceed the model's displacement range (config/model.yaml)."""
        d_max_m = ModelParams.from_config().d_max * MM
        if params.d_max > d_max_m:
            return (f'd_max = {params.d_max} refused: at most the model\'s d_max = {d_max_m:g} m '
                    f'(config/model.yaml), or 0 for that')
        return None

    def _step_limit_mm(self) -> float:
        """The step limit, mm: the parameter, at most the task's action_max (a full action)."""
        return min(self.params.step_limit / MM, float(self.task.action_max_mm))

    def _d_max_mm(self) -> float:
        """The displacement range, mm: the parameter, or the model's d_max when it is 0."""
        d = self.params.d_max
        return d / MM if d > 0 else float(self.model_d_max_mm)

    def _max_steps(self) -> int:
        m = self.params.max_steps
        return int(self.task.max_steps) if m == 0 else (0 if m < 0 else m)

    def on_params_changed(self, names: list[str]) -> None:
        """Apply a run-time change to the timer or the controller."""
        c, p = self.ctl, self.params
        if 'rate_hz' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / p.rate_hz, self._tick)
        if 'goal' in names:
            goal_mm = np.asarray(p.goal, float) / MM if p.goal else np.asarray(self.task.goal)
            if self.any_goal:            # as a /goal_pose goal: plan, release, heat, drive
                self._start_goal(goal_mm)
            else:
                c.set_goal(goal_mm)
        c.step_limit_mm, c.d_max_mm, c.max_steps = (self._step_limit_mm(), self._d_max_mm(),
                                                    self._max_steps())
        c.input_timeout, c.wait_updates = p.input_timeout, p.wait_state_updates
        c.stop_on_collision, c.resync_tolerance_mm = p.stop_on_collision, p.resync_tolerance / MM
        c.unapplied_timeout = p.unapplied_timeout
        c.arrive_steps = p.arrival_hold_steps
        if self.any_goal:
            self._flow_params()

    # inputs -----------------------------------------------------------------------------
    def _on_joint_states(self, msg: JointState):
        try:
            _, gamma = parse_joint_states(msg.name, msg.position, self.n)
            applied = parse_applied_command(msg.name, msg.position, self._d_max_mm() * MM)
        except ValueError as e:
            self.warn_throttled('joint_states/rejected',
                                f'{self.resolve_topic_name("joint_states")} rejected: {e}')
            return
        t = time.monotonic()
        if self._ctrl_arm is not None:               # the motors' frame -> the model's
            applied = self._ctrl_arm.from_arm_mm(applied / MM) * MM
        self.ctl.set_applied(applied / MM, t)        # the command that produced this state
        if self.any_goal:
            self.flow.set_applied(applied / MM, t)   # its release's unapplied_timeout
        self.ctl.set_joint_states(gamma, t)

    def _on_stiffness(self, msg: Float64MultiArray):
        """``/vsj_stiffness``, or with ``arm_config`` the file's stiffness of /vsj_temperature."""
        arm = self._ctrl_arm
        topic = 'vsj_stiffness' if arm is None else 'vsj_temperature'
        arr, why, kind = validate_array(msg, 3 * self.n, 0.0 if arm is None else None, None,
                                        name=self.resolve_topic_name(topic))
        if arr is None:
            self.warn_throttled(f'{topic}/{kind}', f'{why}; ignored')
            return
        self.ctl.set_stiffness(arr if arm is None else arm.stiffness(arr), time.monotonic())

    def _frame_ok(self, msg: PoseStamped, topic: str) -> bool:
        f = msg.header.frame_id
        if f and f != self.params.frame_id:
            self.warn_throttled(f'{topic}/frame',
                                f'{self.resolve_topic_name(topic)} in frame {f!r}, expected '
                                f'{self.params.frame_id!r}; ignored')
            return False
        return True

    def _pose_position(self, msg: PoseStamped, topic: str, limit_m: float):
        """The message's position (m) if finite, within ``limit_m`` and in our frame.

        Else None (with a rate-limited warning).
        """
        p = msg.pose.position
        name = f'{self.resolve_topic_name(topic)} position'
        arr, why, kind = validate_array([p.x, p.y, p.z], 3, -limit_m, limit_m, name=name, unit='m')
        if arr is None:
            self.warn_throttled(f'{topic}/{kind}', f'{why}; ignored')
            return None
        return arr if self._frame_ok(msg, topic) else None

    def _on_tip(self, msg: PoseStamped):
        arr = self._pose_position(msg, 'tip_pose', 10.0)
        if arr is not None:
            self.ctl.set_tip(arr / MM, time.monotonic())

    def _on_collision(self, msg: Bool):
        self.ctl.set_collision(bool(msg.data), time.monotonic())

    def _on_ready(self, msg: Bool):
        if bool(msg.data) != self.ready:
            self.get_logger().info(f'{self.resolve_topic_name("stiffness_ready")} = '
                                   f'{str(bool(msg.data)).lower()}')
        self.ready = bool(msg.data)
        if self.any_goal and self.flow.stiffness_ready(self.ready, self._target_met()):
            self._start_driving()

    def _target_met(self) -> bool:
        """The measured /vsj_stiffness meets the plan's within ``stiffness_tolerance``."""
        return self.flow.target_met(self.ctl.inputs.get('vsj_stiffness'),
                                    self.params.stiffness_tolerance)

    def _on_goal(self, msg: PoseStamped):
        arr = self._pose_position(msg, 'goal_pose', 1.0)
        if arr is not None and self.any_goal:
            self._start_goal(arr / MM)
        elif arr is not None:
            self.ctl.set_goal(arr / MM)
            self.get_logger().info(f'new goal {np.round(arr, 4).tolist()} m from '
                                   f'{self.resolve_topic_name("goal_pose")}')

    def _on_arm_fault(self, msg: String):
        """The arm latched a fault (safe state): end the episode, release nothing, say why."""
        if not msg.data or msg.data == self.arm_fault:
            self.arm_fault = msg.data
            return
        self.arm_fault = msg.data
        reason = f'arm fault: {msg.data}'
        if not self.ctl.done:          # (an episode already ending, e.g. on stiffness_ready
            self.ctl.finish(reason)    # lost in the same instant, still gets the fault named)
        status = {'status': 'done', 'reason': reason, 'aborted': True, 'success': False,
                  'steps': self.ctl.steps, 'fault': msg.data.split(':', 1)[0]}
        if not hasattr(self, 'pub_goal_status'):
            self.pub_goal_status = self.create_publisher(String, 'goal_status', QOS_STATUS)
        self.pub_goal_status.publish(String(data=json.dumps(status)))
        self.get_logger().error(f'episode ended: {reason}')
        if not self.any_goal and not self._done_announced:
            self._episode_done()
        self._publish_status()

    def _on_restart(self, request, response):
        if self.any_goal:                # an episode starts with a goal (plan, release, heat)
            response.success = False
            response.message = 'any-goal mode: send a goal on goal_pose'
            self.get_logger().warning(f'~/restart refused: {response.message}')
            return response
        self.ctl.reset()
        self._done_announced = False
        self.pub_done.publish(Bool(data=False))
        self._publish_status()
        response.success = True
        response.message = 'new episode from D = 0 (the tendons are released first)'
        self.get_logger().info(response.message)
        return response

    # the step ---------------------------------------------------------------------------
    def _load_arm(self):
        """The controller's arm file (``arm_config``, calibration.control.ControllerArm)."""
        if not self.params.arm_config:
            return None
        from origami_ros.calibration.control import ControllerArm  # noqa: PLC0415
        try:
            return ControllerArm.load(self.params.arm_config, self.n)
        except (OSError, ValueError) as e:
            raise StartupError(f'policy_node: {e}') from None

    def _arm_model(self):
        """The controller's model from ``arm_config``, or None (the nominal one)."""
        return None if self._ctrl_arm is None else self._ctrl_arm.model()

    def _start_guard(self) -> None:
        """Build the command guard (parameter ``command_guard``) in a thread, after start-up.

        Its module, numba and its model kernels (numba cache) load while the node already
        answers, not before its ready line nor inside a policy tick (that would stall the
        callbacks); no policy step runs before it is there (:meth:`_guard_loaded`), and heating
        the joints takes longer anyway. The controller gets its one-arm filter once loaded.
        """
        self._guard_warm = None
        if not self.params.command_guard:
            return
        n, obstacles = self.n, self.task.obstacles
        step, d_max = self._step_limit_mm(), self._d_max_mm()
        arm_model = self._arm_model()

        def build():
            t0 = time.perf_counter()
            # lazy: numba and the guard's model kernels
            from origami_ros.guard.command_guard import CommandGuard  # noqa: PLC0415
            from origami_ros.guard.settings import load_guard_settings  # noqa: PLC0415
            shield, corrector = load_guard_settings()
            guard = CommandGuard(obstacles, n, shield=shield, corrector=corrector,
                                 step_limit_mm=step, d_max_mm=d_max, model=arm_model)
            S = np.full(3 * n, 1.0)
            eq = guard.model.solve(np.zeros(3), S)
            guard.filter_one(np.zeros(3), np.array([1.0, 0.0, 0.0]), eq.chords,
                             eq.tip_position, S, eq.tip_position + [1.0, 0.0, 0.0])
            return guard.filter_one, time.perf_counter() - t0

        # a daemon thread (not a pool's): a process that stops meanwhile does not wait for it
        fut: Future = Future()

        def run():
            try:
                fut.set_result(build())
            except BaseException as e:
                fut.set_exception(e)
        threading.Thread(target=run, name='guard', daemon=True).start()
        self._guard_warm = fut

    def _guard_loaded(self) -> bool:
        """Whether the command guard can filter (its kernels loaded); logs the outcome once."""
        f = getattr(self, '_guard_warm', None)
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
        self.get_logger().info(f'command guard loaded ({dt:.1f} s after the ready line)')
        return True

    def _act(self, obs):
        t0 = time.perf_counter()
        if self._follow is not None:     # a scene: the model-based closed loop (docs/scenes.md)
            path, t = self._follow
            self._follow = (path, t + 1)
            target = path[min(t + 1, len(path) - 1)]
            return np.clip((target - np.asarray(obs[:3], float)) / self.task.action_max_mm,
                           -1.0, 1.0)
        a = self.policy.act(obs)
        self.inference_times.append(time.perf_counter() - t0)
        if len(self.inference_times) > 10000:
            del self.inference_times[:5000]
        return a

    def _publish(self, cmd_mm: np.ndarray):
        """Publish a command (mm, (3,)) on ``tendon_command``, clipped to ``[0, d_max]``.

        Every command is counted; at log level debug (``--log-level policy_node:=debug``) each
        is logged with its number, so what the node sent can be told from what a subscriber
        received (DDS delivers nothing a publisher sent before it matched a subscriber).
        """
        c = np.clip(np.asarray(cmd_mm, float), 0.0, self._d_max_mm())
        wire = c if self._ctrl_arm is None else self._ctrl_arm.to_arm_mm(c)   # motors' frame
        m = Float64MultiArray()
        m.data = [float(v) * MM for v in wire]
        self.pub_cmd.publish(m)
        self._last_sent_mm = c.copy()
        self.commands_sent += 1
        log = self.get_logger()
        if log.is_enabled_for(LoggingSeverity.DEBUG):
            log.debug(f'tendon_command #{self.commands_sent}: {list(m.data)} m')

    def _publish_status(self):
        st = self.ctl.status()
        if st != self._status_text:
            self._status_text = st
            self.pub_status.publish(String(data=st))

    def _tick(self):
        if self.any_goal:
            try:
                self._tick_any_goal(time.monotonic())
            except (ValueError, FloatingPointError, RuntimeError) as e:  # never die in the loop
                self.warn_throttled('tick/error', f'any-goal step failed: {e}; holding')
            self._publish_status()
            return
        self._tick_policy(time.monotonic())
        if self.ctl.done and not self._done_announced:
            self._episode_done()
        self._publish_status()

    def _tick_policy(self, now: float):
        if not self._guard_loaded():
            return
        try:
            d = self.ctl.tick(now, self.ready)
        except (ValueError, FloatingPointError, RuntimeError) as e:  # never die in the loop
            self.warn_throttled('tick/error', f'policy step failed: {e}; holding')
            return
        unapplied = self.ctl.command_unapplied
        if unapplied:
            self.warn_throttled('unapplied', unapplied)
        if d.kind == 'wait_ready':
            # (info via rclpy's own per-call-site throttling: ThrottledLogger's info() would share
            # a call site with its warnings, which rclpy refuses)
            self.get_logger().info('waiting for stiffness_ready before commanding',
                                   throttle_duration_sec=5.0)
        elif d.kind == 'hold':
            if self.ctl.phase == Phase.WAIT_READY and self.commands_sent == 0:
                # a normal start: the arm's first states are not there yet (not a warning)
                self.warn_throttled.info('hold/start', f'waiting for the arm (nothing sent '
                                                       f'yet): {d.reason}', period=5.0)
            else:
                self.warn_throttled('hold', f'holding (nothing sent): {d.reason}')
        elif d.kind == 'resend':      # the arm has not applied it (control/resync.py): once more
            self.get_logger().warning(d.reason)
            self._publish(d.command_mm)
        elif d.kind == 'release':
            self._publish(d.command_mm)
            self.warn_throttled.info('release', f'releasing the tendons: {d.reason}')
        elif d.kind == 'command':
            # Clamping at 0 / d_max is what the training environment does (not worth a warning
            # unless d_max was lowered); the step limit only bites when set below action_max.
            if 'step' in d.clamped or 'measured' in d.clamped:
                self.warn_throttled('clamped/step', f'command clamped to the step limit '
                                                    f'{self._step_limit_mm() * MM:g} m')
            if 'range' in d.clamped and self._d_max_mm() < self.model_d_max_mm:
                self.warn_throttled('clamped/range', f'command clamped to [0, '
                                                     f'{self._d_max_mm() * MM:g}] m')
            self._publish(d.command_mm)

    def destroy_node(self):
        """Stop the planner thread (a running plan finishes within its time limit)."""
        if getattr(self, '_pool', None) is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()

    def _episode_done(self):
        self._done_announced = True
        self.pub_done.publish(Bool(data=True))
        dist = self.ctl.distance_mm()
        inf = np.asarray(self.inference_times[-self.ctl.steps:] or [math.nan]) * 1e3
        text = (f'episode done ({self.ctl.done_reason}) after {self.ctl.steps} steps; last '
                f'command {np.round(self.ctl.d_cmd * MM, 5).tolist()} m; tip-goal distance '
                f'before the last step {dist if dist is None else round(dist, 2)} mm; '
                f'inference median {float(np.median(inf)):.2f} ms')
        if self.ctl.done_reason in ('arrived', 'max_steps', 'collision'):
            self.get_logger().info(text)
        else:                                   # an aborted episode
            self.get_logger().warning(text)


def main(args=None):
    """Run the node (console script ``policy_node``)."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
