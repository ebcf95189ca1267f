"""Reconfiguration for a new goal: the order the policy node follows (pure logic, no rclpy).

A goal arriving at run time (``/goal_pose``) goes through these phases
(:class:`GoalFlow`, driven by the node's timer; each method says what to publish):

``planning``   the planner runs (in a worker thread of the node: it never blocks the node's
               callbacks); the arm holds its last command and the policy does not step. The
               plan comes first because an infeasible goal must leave the arm as it is: it is
               refused with a warning naming the closest reachable point, and the flow returns
               to where it was (a running episode continues, an idle arm stays idle).
``releasing``  the tendons are commanded back to 0 in steps of at most the step limit from the
               arm's measured displacement, until the arm reports every tendon within
               ``release_tol_mm`` of 0 (commanded 0 and seen released); the scheduler refuses to
               change stiffness under load, so this comes before the new target. An arm that
               does not apply the release commands ends it as it ends an episode
               (:class:`origami_ros.control.resync.UnappliedWatch`, the same timer and rule as
               :class:`origami_ros.control.policy_controller.PolicyController`): the command is
               re-sent once after ``unapplied_timeout`` s of states that do not apply it, and still
               not applied as long again after that, the flow gives up: ``done`` with
               ``release_reason`` ``command_unapplied: ...`` (:meth:`GoalFlow.release_outcome`:
               aborted, not a success), and nothing more is sent until the next goal.
``heating``    the plan's stiffness goes to the scheduler (``/target_stiffness``); the flow waits
               for ``/stiffness_ready`` true *for this target*: either it dropped (the scheduler
               saw the new target) and came back, or it stayed true while the measured stiffness
               already meets the target within tolerance (the scheduler applies a target the
               joints already meet at once, without dropping readiness).
``driving``    the any-goal policy drives from D = 0 (a new episode) with the goal, the measured
               stiffness and the plan hint in its observation.
``done``       the outcome is published (JSON on ``goal_status``, ``/episode_done`` true).

A new goal in any phase pre-empts the current one and starts again at ``planning``; a plan that
arrives for a goal that has since been replaced is dropped (goal ids).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from origami_ros.control.resync import UnappliedWatch, release_command

PHASES = ('idle', 'planning', 'releasing', 'heating', 'driving', 'done')
#: how a driving episode ends when it is not aborted (arrived: docs/goals.md)
COMPLETED = ('arrived', 'max_steps', 'collision')


@dataclass
class GoalFlow:
    """State of the reconfiguration (module docstring).

    Attributes:
        step_limit_mm: largest change of a tendon command per tick, mm.
        release_tol_mm: a tendon counts as released below this measured displacement, mm.
        phase: current phase (one of ``PHASES``).
        goal_id: id of the latest goal (increases with every goal).
        goal_mm: (3,) the goal being served, mm (None before the first).
        plan: the feasible plan of the goal being served.
        pending_goal: (3,) the goal being planned, mm.
        unapplied_timeout: s of states that do not apply the last release command before it is
            re-sent once, and again before the flow gives up (``policy_node``'s parameter).
        input_timeout: a longer gap between such states restarts the count, s.
        resync_tolerance_mm: an applied command within this of the last one applies it, mm.
        d_max_mm: the top of the command range, mm (the re-send's rule).
        release_reason: why the release gave up (``command_unapplied: ...``), or ``''``.
    """

    step_limit_mm: float = 5.0
    release_tol_mm: float = 0.5
    phase: str = 'idle'
    goal_id: int = 0
    goal_mm: np.ndarray | None = None
    plan: object = None
    pending_goal: np.ndarray | None = None
    unapplied_timeout: float = 1.0
    input_timeout: float = 0.5
    resync_tolerance_mm: float = 0.1
    d_max_mm: float = math.inf
    release_reason: str = ''
    _before: tuple = field(default=('idle', None, None), repr=False)
    _seen_not_ready: bool = False
    _target_sent: bool = False
    _release_last: np.ndarray | None = field(default=None, repr=False)
    _unapplied: UnappliedWatch = field(default_factory=UnappliedWatch, repr=False)

    def new_goal(self, goal_mm: np.ndarray) -> int:
        """A new goal pre-empts whatever runs; returns its id (give it to :meth:`planned`)."""
        if self.phase != 'planning':
            self._before = (self.phase, self.goal_mm, self.plan)
        self.goal_id += 1
        self.phase = 'planning'
        self.pending_goal = np.asarray(goal_mm, dtype=np.float64).reshape(3)
        return self.goal_id

    def planned(self, goal_id: int, plan: object) -> str:
        """The planner's result for goal ``goal_id``.

        Returns:
            ``stale`` (a newer goal came meanwhile: ignored), ``refused`` (infeasible: the flow
            is back where it was before the goal) or ``accepted`` (now ``releasing``).
        """
        if goal_id != self.goal_id or self.phase != 'planning':
            return 'stale'
        if not plan.feasible:
            self.phase, self.goal_mm, self.plan = self._before
            return 'refused'
        self.goal_mm = self.pending_goal
        self.plan = plan
        self.phase = 'releasing'
        self._target_sent = False
        self._seen_not_ready = False
        self.release_reason = ''
        self._release_last = None
        self._unapplied.clear()
        return 'accepted'

    def failed(self, goal_id: int) -> bool:
        """The planner failed (raised) for goal ``goal_id``: refuse it like an infeasible goal.

        Args:
            goal_id: the id :meth:`new_goal` returned.

        Returns:
            True when the goal was refused (the flow is back where it was before the goal),
            False when a newer goal came meanwhile (ignored).
        """
        if goal_id != self.goal_id or self.phase != 'planning':
            return False
        self.phase, self.goal_mm, self.plan = self._before
        return True

    def set_applied(self, applied_mm: np.ndarray, t: float) -> None:
        """Feed the command a state says the arm applies (``tendon_<k>_command``), received at t.

        Counted while releasing against the last release command (:class:`UnappliedWatch`).

        Args:
            applied_mm: (3,) the applied command, mm.
            t: the state's receive time, s.
        """
        if self.phase == 'releasing':
            self._unapplied.observe(applied_mm, self._release_last, t, self.resync_tolerance_mm,
                                    self.input_timeout)

    def release_command(self, measured_mm: np.ndarray,
                        commanded_mm: np.ndarray | None) -> tuple[np.ndarray | None, bool]:
        """The next command while releasing, and whether the tendons are seen released.

        Args:
            measured_mm: (3,) the command the arm applies (its measured reference), mm.
            commanded_mm: (3,) the last command sent, mm (None if none).

        Returns:
            ``(command (3,) mm, released)``: the command steps towards 0 by at most the step
            limit from the measured displacement, and from the last command too where that may
            still be on its way to the arm (:func:`origami_ros.control.resync.release_command`);
            released when it is 0 and every measured displacement is below ``release_tol_mm``
            (the flow then moves on to ``heating``). Once the states (:meth:`set_applied`) have
            not applied the last release command for ``unapplied_timeout`` s it is re-sent
            (the same command) once, if still within the step limit of the applied command;
            after that, ``(None, False)``: the flow gave up (now ``done``, with
            ``release_reason``), and while it stays so, nothing is sent.
        """
        if self.phase != 'releasing':
            return None, False
        m = np.maximum(np.asarray(measured_mm, dtype=np.float64).reshape(3), 0.0)
        last = self._release_last
        if last is not None and self._unapplied.due(self.unapplied_timeout):
            why = self._unapplied.timed_out(last, m, self.unapplied_timeout, self.step_limit_mm,
                                            self.d_max_mm)
            if not why:
                return last.copy(), False
            self.release_reason = (
                why + f'; releasing for goal {self.goal_id} given up, holding: nothing more is '
                      f'sent until the next goal')
            self.phase = 'done'
            return None, False
        cmd = release_command(m, commanded_mm, self.step_limit_mm)
        if last is None or np.any(np.abs(cmd - last) > self.resync_tolerance_mm):
            self._unapplied.clear()     # a new command (a repeated release step is not)
        self._release_last = cmd.copy()
        released = bool(np.all(cmd == 0.0) and np.all(m < self.release_tol_mm))
        if released:
            self.phase = 'heating'
        return cmd, released

    def release_outcome(self, tip_mm: np.ndarray | None) -> dict:
        """The extra fields of the ``done`` record of a release that gave up (``release_reason``).

        Args:
            tip_mm: the last measured tip position, mm, (3,), or None (none yet).

        Returns:
            The fields of :meth:`outcome`: ``aborted`` true, ``success`` false, ``reason`` the
            release's, ``steps`` 0 (no policy step ran); tip and distance None without a tip.
        """
        tip = None if tip_mm is None else np.asarray(tip_mm, dtype=np.float64).reshape(3)
        dist = None if tip is None else round(float(np.linalg.norm(tip - self.goal_mm)), 3)
        return {'final_tip_mm': None if tip is None else np.round(tip, 3).tolist(),
                'final_distance_mm': dist, 'collided': False, 'success': False, 'aborted': True,
                'reason': self.release_reason, 'steps': 0,
                'stiffness': np.round(self.plan.stiffness, 4).tolist(),
                'plan_s': round(float(self.plan.solve_s), 3), 'feasible': True}

    def target_to_send(self, ready_now: bool) -> np.ndarray | None:
        """The stiffness to publish on ``/target_stiffness`` once per heating phase, else None.

        Args:
            ready_now: the latest ``/stiffness_ready``. When it is already false (the
                scheduler is still heating to an earlier target) the drop has been seen: the
                next true counts.
        """
        if self.phase == 'heating' and not self._target_sent:
            self._target_sent = True
            self._seen_not_ready = not ready_now
            return np.asarray(self.plan.stiffness, dtype=np.float64)
        return None

    def stiffness_ready(self, ready: bool, target_met: bool = False) -> bool:
        """Feed ``/stiffness_ready``; True when the flow may start driving (now ``driving``).

        Args:
            ready: the latest ``/stiffness_ready``.
            target_met: the measured stiffness meets the plan's within the tolerance.
        """
        if self.phase != 'heating' or not self._target_sent:
            return False
        if not ready:
            self._seen_not_ready = True
            return False
        if self._seen_not_ready or target_met:
            self.phase = 'driving'
            return True
        return False

    def finished(self) -> None:
        """The driving episode is over (now ``done``)."""
        if self.phase == 'driving':
            self.phase = 'done'

    # what the node publishes (pure: the node only sends it) --------------------------------
    def status(self, status: str, **extra: object) -> dict:
        """The ``/goal_status`` record of a phase change or an outcome.

        Args:
            status: ``planning``, ``refused``, ``releasing``, ``heating``, ``driving`` or
                ``done``.
            **extra: more fields (JSON-serialisable).

        Returns:
            ``{"goal_id", "status", "goal_mm", **extra}``; ``goal_mm`` (mm, 4 decimals) is the
            goal being planned for ``planning`` / ``refused``, else the goal being served.
        """
        g = self.pending_goal if status in ('planning', 'refused') else self.goal_mm
        return {'goal_id': self.goal_id, 'status': status,
                'goal_mm': None if g is None else np.round(g, 4).tolist(), **extra}

    @staticmethod
    def planned_fields(outcome: str, plan: object) -> dict:
        """The extra ``/goal_status`` fields of :meth:`planned`'s outcome.

        Args:
            outcome: ``refused`` or ``accepted`` (the ``releasing`` record).
            plan: the planner's result.

        Returns:
            ``refused``: the closest reachable tip and its distance, mm, and the planning time;
            ``accepted``: the planning time, the plan's stiffness, its ``scenario_score`` (None
            when not scored) and ``rated_robust``
            (:attr:`~origami_ros.design.planner.ReachPlan.rated_robust`: false means a real
            arm a little off the design may miss the goal).
        """
        if outcome == 'refused':
            return {'closest_tip_mm': np.round(plan.closest_tip, 3).tolist(),
                    'closest_distance_mm': round(float(plan.final_distance_mm), 3),
                    'plan_s': round(float(plan.solve_s), 3)}
        score = plan.stats.get('scenario_score')
        return {'plan_s': round(float(plan.solve_s), 3),
                'stiffness': np.round(plan.stiffness, 4).tolist(),
                'scenario_score': None if score is None else round(float(score), 3),
                'rated_robust': bool(plan.rated_robust)}

    def target_met(self, stiffness: np.ndarray | None, tolerance: float) -> bool:
        """Whether a measured stiffness (3N,) meets the plan's within ``tolerance``."""
        return bool(stiffness is not None and self.plan is not None and np.all(
            np.abs(np.asarray(stiffness, dtype=np.float64) - self.plan.stiffness) <= tolerance))

    @staticmethod
    def outcome_due(done_reason: str, acknowledged: bool, waited_s: float,
                    timeout_s: float) -> bool:
        """Whether the outcome of a finished driving episode can be published now.

        An aborted episode (anything but ``arrived``, ``max_steps`` or ``collision``) is
        reported once its
        release has finished, i.e. at once when asked; a completed one once the arm has reported
        the state of the last command, or ``timeout_s`` after the episode ended (an arm reset or
        restarted meanwhile never reports it).

        Args:
            done_reason: the controller's ``done_reason``.
            acknowledged: the arm reported applying the last command.
            waited_s: seconds since the controller ended the episode.
            timeout_s: the longest wait for that state, s.
        """
        return (done_reason not in COMPLETED or acknowledged or
                waited_s > timeout_s)

    def outcome(self, tip_mm: np.ndarray, done_reason: str, collision: bool, steps: int,
                success_mm: float) -> dict:
        """The extra fields of the ``done`` record, and moves the flow to ``done``.

        Args:
            tip_mm: the last measured tip position, mm, (3,).
            done_reason: the controller's ``done_reason``.
            collision: the controller saw a collision.
            steps: policy steps of the episode.
            success_mm: the task's success distance, mm.

        Returns:
            ``final_tip_mm``, ``final_distance_mm``, ``collided``, ``success`` (within
            ``success_mm``, no collision, not aborted), ``aborted`` (anything but ``arrived``,
            ``max_steps`` or ``collision``: the arm jumped or readiness was lost), ``reason``,
            ``steps``, the
            plan's ``stiffness`` and ``plan_s``, ``feasible``.
        """
        self.finished()
        tip = np.asarray(tip_mm, dtype=np.float64).reshape(3)
        dist = float(np.linalg.norm(tip - self.goal_mm))
        collided = done_reason == 'collision' or bool(collision)
        aborted = done_reason not in COMPLETED
        return {'final_tip_mm': np.round(tip, 3).tolist(), 'final_distance_mm': round(dist, 3),
                'collided': collided, 'success': dist < float(success_mm) and not collided and
                not aborted, 'aborted': aborted, 'reason': done_reason, 'steps': int(steps),
                'stiffness': np.round(self.plan.stiffness, 4).tolist(),
                'plan_s': round(float(self.plan.solve_s), 3), 'feasible': True}
