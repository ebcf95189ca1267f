"""The any-goal session of ``policy_node``: goals in, plans, releases, heating, episodes out.

Pure logic (no rclpy): :class:`GoalSession` drives a :class:`~origami_ros.control.goal_flow.
GoalFlow` (the order: plan, release, heat, drive) and the node's
:class:`~origami_ros.control.policy_controller.PolicyController` (the driving episode), runs the
planner in a worker thread, and says what to publish through an :class:`Outlet` the node gives
it (commands, the stiffness target, ``/goal_status`` records, ``/episode_done``, log lines). The
node's timer calls :meth:`GoalSession.tick`; its callbacks hand over goals
(:meth:`~GoalSession.start_goal`), readiness (:meth:`~GoalSession.on_ready`) and scenes
(:meth:`~GoalSession.replan_in_scene`). Behaviour: ``docs/policy_node.md``, "Any goal".
"""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from origami_ros.control.goal_flow import GoalFlow
from origami_ros.control.policy_controller import Phase, PolicyController
from origami_ros.units import MM

__all__ = ['GoalSession', 'Outlet', 'SessionSettings']


class Outlet(Protocol):
    """What the session publishes and logs, through the node."""

    def command(self, cmd_mm: np.ndarray) -> None:
        """Publish a tendon command, mm (3,)."""

    def target(self, stiffness: np.ndarray) -> None:
        """Publish the stiffness target (3N,) for the scheduler."""

    def goal_status(self, record: dict) -> None:
        """Publish a ``/goal_status`` record."""

    def episode_done(self, done: bool) -> None:
        """Publish ``/episode_done``."""

    def policy_step(self, now: float) -> None:
        """Run one step of the controller and publish what it decides."""

    def log(self, level: str, text: str) -> None:
        """A log line at ``info``, ``warning`` or ``error``."""

    def warn_throttled(self, key: str, text: str) -> None:
        """A rate-limited warning, limited per ``key``."""


@dataclass
class SessionSettings:
    """The node's parameters the session follows (mm, s, model units).

    No defaults: :meth:`~origami_ros.control.policy_runtime.PolicyRuntime.session_settings` fills
    every field from ``policy_node``'s parameters (``config/params/policy_node.yaml``).
    """

    step_limit_mm: float
    d_max_mm: float
    release_tol_mm: float
    unapplied_timeout: float
    input_timeout: float
    resync_tolerance_mm: float
    stiffness_tolerance: float
    planner_time_limit: float


class GoalSession:
    """One any-goal policy node's goals, in the order of :class:`GoalFlow` (module docstring).

    Args:
        ctl: the node's controller (its episodes are the driving phases).
        task: the task (its goal region, walls, success distance), replaced by a scene's.
        n_modules: the arm's modules.
        plan_model: the planner's model (used by the worker thread only).
        outlet: what the session publishes through.
        settings: the node's parameters.
        hint: the plan hint of the observation (filled when driving starts; shared with the
            node's observation builder).
    """

    def __init__(self, ctl: PolicyController, task: Any, n_modules: int, plan_model: Any,
                 outlet: Outlet, settings: SessionSettings, hint: np.ndarray):
        self.ctl, self.task, self.n, self.out = ctl, task, n_modules, outlet
        self.scene = None
        self.hint = hint
        self.settings = settings
        self.flow = GoalFlow(step_limit_mm=settings.step_limit_mm,
                             release_tol_mm=settings.release_tol_mm)
        self.configure(settings)
        self.ctl.finish('no goal yet')
        self.done_announced = True
        self.follow: tuple | None = None    # (tendon path, step) while the plan is followed
        self._ctl_done_at: float | None = None
        self._plan_model = plan_model
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='planner')
        self._plans: dict = {}
        self._verdict_fields: dict = {}

    def configure(self, settings: SessionSettings) -> None:
        """Apply the node's (changed) parameters to the flow's release."""
        self.settings = s = settings
        f = self.flow
        f.step_limit_mm, f.d_max_mm = s.step_limit_mm, s.d_max_mm
        f.unapplied_timeout, f.input_timeout = s.unapplied_timeout, s.input_timeout
        f.resync_tolerance_mm = s.resync_tolerance_mm

    def shutdown(self) -> None:
        """Stop the planner thread (a running plan finishes within its time limit)."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    def status(self, status: str, **extra: Any) -> None:
        """Publish a ``/goal_status`` record (:meth:`GoalFlow.status`)."""
        self.out.goal_status(self.flow.status(status, **extra))

    # goals ------------------------------------------------------------------------------
    def start_goal(self, goal_mm: np.ndarray) -> None:
        """A new goal (mm): the goal rule, then planning in the worker thread."""
        from origami_ros.design.goal_rules import check_run_time_goal  # noqa: PLC0415 - lazy
        verdict = check_run_time_goal(goal_mm, self.task, fmt='m')
        if verdict.refused:             # outside the workspace: at once, nothing planned
            gid = self.flow.new_goal(goal_mm)
            self.flow.failed(gid)
            self.out.log('warning', f'goal {gid}: {verdict.message}. The arm is left as it is.')
            self.status('refused', **verdict.fields())
            return
        if verdict.message:
            self.out.log('warning', f'goal {self.flow.goal_id + 1}: {verdict.message}')
        self._verdict_fields = verdict.fields()
        gid = self.flow.new_goal(goal_mm)
        self._plans[gid] = (np.asarray(goal_mm, float), self._pool.submit(self._plan, goal_mm))
        self.out.log('info', f'goal {gid}: {np.round(np.asarray(goal_mm) * MM, 4).tolist()} m; '
                             f'planning a design for it')
        self.status('planning', **self._verdict_fields)

    def _plan(self, goal_mm: np.ndarray) -> Any:
        from origami_ros.design import plan_reach  # noqa: PLC0415 - lazy: numba kernels
        limit = float(self.settings.planner_time_limit)
        if self.scene is not None:       # warm starts for this scene (docs/scenes.md)
            from origami_ros.design.scene_plan import plan_in_scene  # noqa: PLC0415
            return plan_in_scene(goal_mm, self.task, seed=0, time_limit_s=limit,
                                 model=self._plan_model)
        return plan_reach(goal_mm, self.task, n_modules=self.n, seed=0, time_limit_s=limit,
                          model=self._plan_model)

    def _collect_plans(self) -> None:
        for gid, (goal_mm, fut) in list(self._plans.items()):
            if not fut.done():
                continue
            del self._plans[gid]
            try:
                plan = fut.result()
            except Exception as e:  # a planner error refuses the goal, never kills the node
                self.out.log('error', f'goal {gid}: planner failed: {e}')
                if self.flow.failed(gid):
                    self.status('refused', error=str(e))
                continue
            outcome = self.flow.planned(gid, plan)
            if outcome == 'refused':
                c = np.round(plan.closest_tip * MM, 4).tolist()
                self.out.log('warning',
                             f'goal {gid} {np.round(goal_mm * MM, 4).tolist()} m refused: no '
                             f'design reaches it (planner, {plan.solve_s:.2f} s); the closest '
                             f'reachable point found is {c} m, {plan.final_distance_mm:.1f} mm '
                             f'away. The arm is left as it is.')
                self.status('refused', **self.flow.planned_fields(outcome, plan))
            elif outcome == 'accepted':
                self._accepted(gid, plan)

    def _accepted(self, gid: int, plan: Any) -> None:
        self.out.log('info', f'goal {gid}: plan found in {plan.solve_s:.2f} s (final distance '
                             f'{plan.final_distance_mm:.2f} mm); releasing the tendons')
        if not plan.rated_robust:
            score = plan.stats.get('scenario_score')
            share = 'an unknown share' if score is None else f'{100 * score:.0f} %'
            self.out.log('warning',
                         f'goal {gid} is rated fragile: on arms whose stiffness is off the '
                         f'design by up to ±10 % and ±0.05 the commands reach it on {share} of '
                         f'them (planner scenario score); the real arm may miss it')
        self.status('releasing', **self.flow.planned_fields('accepted', plan))

    # the timer --------------------------------------------------------------------------
    def tick(self, now: float, ready: bool, last_sent_mm: np.ndarray | None) -> None:
        """One timer period: collect plans, then the phase's work."""
        self._collect_plans()
        ph = self.flow.phase
        if ph == 'releasing':
            self._release(now, ready, last_sent_mm)
        elif ph == 'heating':
            if self.flow.stiffness_ready(ready, self.target_met()):
                self._start_driving()
        elif ph == 'driving':
            self.out.policy_step(now)
            # the outcome once the controller is DONE (an aborted episode: after its release,
            # from the applied command, has finished); after max_steps, once the arm has
            # reported the state of the last command, or input_timeout after it (an arm that
            # was reset or restarted meanwhile never reports it)
            if self.ctl.phase == Phase.DONE and not self.done_announced:
                if self._ctl_done_at is None:
                    self._ctl_done_at = now
                if self.flow.outcome_due(self.ctl.done_reason, self.ctl.last_command_acknowledged,
                                         now - self._ctl_done_at, self.settings.input_timeout):
                    self._episode_over()
        # planning: hold (the arm keeps its last command); idle / done: nothing to do

    def _release(self, now: float, ready: bool, last_sent_mm: np.ndarray | None) -> None:
        applied = self.ctl.inputs.get('applied')
        if applied is None or self.ctl.inputs.stale(now, self.settings.input_timeout,
                                                    ('applied',)):
            self.out.warn_throttled('release/stale', 'releasing: no fresh /joint_states; holding')
            return
        # from the command the arm applies (the re-synchronisation rule, control/resync.py)
        cmd, released = self.flow.release_command(applied, last_sent_mm)
        if cmd is None:             # the arm did not apply the release: given up, holding
            out = self.flow.release_outcome(self.ctl.inputs.get('tip_pose'))
            self.out.log('warning', f'goal {self.flow.goal_id}: {out["reason"]}')
            self.status('done', **out)
            return
        self.out.command(cmd)
        if released:
            self.out.target(self.flow.target_to_send(ready))
            self.out.log('info', f'goal {self.flow.goal_id}: tendons released; new stiffness '
                                 f'sent to the scheduler; waiting for stiffness_ready')
            self.status('heating')

    def on_ready(self, ready: bool) -> None:
        """``/stiffness_ready`` changed or repeated: driving may start."""
        if self.flow.stiffness_ready(ready, self.target_met()):
            self._start_driving()

    def target_met(self) -> bool:
        """The measured /vsj_stiffness meets the plan's within ``stiffness_tolerance``."""
        return self.flow.target_met(self.ctl.inputs.get('vsj_stiffness'),
                                    self.settings.stiffness_tolerance)

    def _start_driving(self) -> None:
        from origami_ros.envs.goals import plan_hint  # noqa: PLC0415 - lazy, any goal only
        plan = self.flow.plan
        self.hint[:] = plan_hint(plan.tendon_path)
        # in a scene the plan's path is followed through the guard (the policy was trained on
        # its task's walls and does not see the boxes; docs/decisions.md "Unseen scenes")
        self.follow = (np.asarray(plan.tendon_path, float), 0) if self.scene is not None \
            else None
        self.ctl.reset()
        self.ctl.set_goal(self.flow.goal_mm)
        self.done_announced = False
        self._ctl_done_at = None
        self.out.episode_done(False)
        self.out.log('info', f'goal {self.flow.goal_id}: /stiffness_ready; the policy drives')
        self.status('driving')

    def follow_action(self, obs: np.ndarray, action_max_mm: float) -> np.ndarray | None:
        """In a scene, the next step along the plan's tendon path as an action; else None."""
        if self.follow is None:
            return None
        path, t = self.follow
        self.follow = (path, t + 1)
        target = path[min(t + 1, len(path) - 1)]
        return np.clip((target - np.asarray(obs[:3], float)) / action_max_mm, -1.0, 1.0)

    def _episode_over(self) -> None:
        self.done_announced = True
        c = self.ctl
        out = self.flow.outcome(c.inputs.get('tip_pose'), c.done_reason, c.collision, c.steps,
                                float(self.task.success_mm))
        self.status('done', **out)
        self.out.episode_done(True)
        self.out.log('warning' if out['aborted'] else 'info',
                     f'goal {self.flow.goal_id}: episode done ({c.done_reason}) after '
                     f'{c.steps} steps; final distance {out["final_distance_mm"]:.2f} mm, '
                     f'collided {out["collided"]}, success {out["success"]}')

    # scenes -----------------------------------------------------------------------------
    def replan_in_scene(self, n_boxes: int) -> None:
        """A new scene was accepted: a running goal ends here and is planned again in it."""
        self.status('scene', n_boxes=n_boxes)
        f = self.flow
        if f.phase in ('planning', 'releasing', 'heating', 'driving') \
                and (f.goal_mm is not None or f.phase == 'planning'):
            goal = f.pending_goal if f.phase == 'planning' else f.goal_mm
            if f.phase == 'driving':
                self.ctl.finish('scene_changed')
                self.done_announced = True
            # the running goal ends here: a refused re-plan leaves the arm where it is
            f.phase = 'done'
            self.out.log('info', 'the running goal is planned again in the new scene')
            self.start_goal(goal)

    @staticmethod
    def status_json(record: dict) -> str:
        """A ``/goal_status`` record as the message's JSON text."""
        return json.dumps(record)
