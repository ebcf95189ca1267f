"""The policy on the arm: :class:`PolicyController`, the logic of ``policy_node`` (no rclpy).

``policy_node`` is thin glue around :class:`PolicyController`: the node feeds it the latest
inputs with their receive times and publishes what its ``tick`` decides. Units here are the
model's (mm, rad, model stiffness); the node converts at the ROS boundary (m).

One policy step mirrors one step of the training/evaluation environment
(:class:`origami_ros.envs.core.ReachCore`): the observation is built from the controller's own
*commanded* displacements ``D`` (starting at 0, the straight arm), the measured stiffness, the
chords ``b = b_ini cos(gamma / 2)`` of the measured fold angles, the goal and the measured tip;
the action ``a`` in ``[-1, 1]^3`` changes the command by ``a * action_max_mm``, which is then
clamped to the step limit and to ``[0, d_max]``.

Safety: every command follows the re-synchronisation and release rule of
:mod:`origami_ros.control.resync` (read it first); the controller adds the episode around it.

``wait_ready``  no episode yet: ``stiffness_ready`` is not (yet) true; nothing is sent.
``release``     releasing the tendons (before an episode, or after one ended abnormally).
``hold``        an input is missing or older than ``input_timeout``: nothing is sent.
``wait_state``  the arm has not reported ``wait_updates`` states of the last command yet
                (``joint_states`` whose ``tendon_<k>_command`` is that command: stepping on an
                older, still queued state would break the one-to-one correspondence with the
                offline episode): nothing is sent this tick.
``command``     a policy step: publish ``command_mm``.
``resend``      the arm has not applied the last command for ``unapplied_timeout`` s: publish it
                (``command_mm``, the same command) once more.
``done``        the episode is over (``max_steps``, a collision with ``stop_on_collision``, an
                abort above, or ``command_unapplied``): nothing more until
                :meth:`PolicyController.reset`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from origami_ros.control.input_tracker import InputTracker
from origami_ros.control.joint_state import chords_from_angles
from origami_ros.control.resync import (
    RELEASE_STATES,
    UNAPPLIED_STATES,
    UnappliedWatch,
    clamp_command,
    measured_rule,
    release_command,
    within_rule,
)
from origami_ros.envs.arrival import held_within
from origami_ros.units import D_MAX_MM

__all__ = ['Phase', 'Decision', 'PolicyController']


class Phase:
    """The phases of :class:`PolicyController` (string constants, the node's status text).

    A new flow (e.g. goal -> release -> plan -> stiffness -> drive) is a new phase handled in
    :meth:`PolicyController.tick` beside these.
    """

    WAIT_READY = 'wait_ready'   # no episode running: waiting for stiffness_ready (and inputs)
    RELEASING = 'releasing'     # ramping the tendons to 0, step_limit per step
    RUNNING = 'running'         # the episode: one policy step per tick
    DONE = 'done'               # the episode is over; nothing is commanded until reset()


@dataclass
class Decision:
    """What :meth:`PolicyController.tick` decided.

    Attributes:
        kind: ``wait_ready``, ``hold``, ``wait_state``, ``command``, ``resend``, ``release`` or
            ``done``.
        command_mm: what to publish (mm, (3,)), or None: publish nothing.
        reason: why, in words.
        clamped: what :func:`clamp_command` clamped (``''``: nothing).
    """

    kind: str
    command_mm: np.ndarray | None = None
    reason: str = ''
    clamped: str = ''


@dataclass
class PolicyController:
    """The policy on the arm, with the re-synchronisation rule (see the module docstring).

    Args:
        act: ``act(obs) -> action (3,)`` in ``[-1, 1]`` (``LoadedPolicy.act``).
        build_obs: ``build_obs(d_cmd_mm, stiffness, chords (N,3) mm, goal_mm, tip_mm)``
            (``origami_ros.envs.tasks.build_observation``).
        n_modules: N.
        goal_mm: goal position, mm, (3,).
        b_ini: straight-arm chord, mm.
        action_max_mm: command change of a full action, mm.
        step_limit_mm: largest change of a command per step and largest difference between a
            command and the arm's applied command, mm.
        d_max_mm: commands are clamped to ``[0, d_max_mm]``.
        max_steps: steps per episode (0: no limit).
        input_timeout: inputs older than this (s) are stale.
        wait_updates: states of the last command required before the next step: joint_states
            whose applied command is the last command, and as many tip_pose updates.
        stop_on_collision: end the episode on a collision.
        resync_tolerance_mm: the arm's applied command may differ from ours by this much before
            it counts as a jump of the arm's state.
        unapplied_timeout: s of fresh states that do not apply our last command (while an
            episode runs or the tendons are released) before it is re-sent, and again before
            the episode ends with ``command_unapplied`` and the controller holds (module
            docstring). At least a few state periods: a command normally shows in the next
            state or two.
        guard: ``guard(d_cmd, proposed, chords (N, 3), tip, stiffness, goal) -> command`` (mm),
            called on every policy command after the clamps above (a
            :meth:`origami_ros.guard.command_guard.CommandGuard.filter_one`: shield and terminal
            corrector on the nominal model); None: the policy's command as it is. Its command
            lies, per tendon, between ``d_cmd`` and the clamped one, so the rules above hold.
        arrive_steps: the episode ends (``arrived``) once the measured tip was within
            ``arrive_mm`` of the goal in the states of this many consecutive commands
            (:mod:`origami_ros.envs.arrival`); 0: only ``max_steps`` ends it.
        arrive_mm: the arrival radius, mm (the task's ``success_mm``).
    """

    act: Callable[[np.ndarray], np.ndarray]
    build_obs: Callable[..., np.ndarray]
    n_modules: int
    goal_mm: np.ndarray
    b_ini: float
    action_max_mm: float = 5.0
    step_limit_mm: float = 5.0
    d_max_mm: float = D_MAX_MM
    max_steps: int = 100
    input_timeout: float = 0.5
    wait_updates: int = 2
    stop_on_collision: bool = True
    resync_tolerance_mm: float = 0.1
    unapplied_timeout: float = 1.0
    guard: Callable[..., np.ndarray] | None = None
    arrive_steps: int = 0
    arrive_mm: float = 3.0
    d_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    steps: int = 0
    phase: str = Phase.WAIT_READY
    done_reason: str = ''
    last_command: np.ndarray | None = None
    last_action: np.ndarray | None = None
    last_obs: np.ndarray | None = None

    STATE = ('joint_states', 'vsj_stiffness', 'tip_pose', 'applied')

    def __post_init__(self) -> None:
        self.goal_mm = np.asarray(self.goal_mm, dtype=np.float64).reshape(3)
        self.inputs = InputTracker(self.STATE)
        self._snap: dict[str, int] | None = None
        self._acks = 0          # states acknowledging the last command (applied == it)
        self._after_release = Phase.WAIT_READY
        self._d_prev = np.zeros(3)
        self._jumped: np.ndarray | None = None   # the first applied command that jumped
        self._unapplied = UnappliedWatch()   # states that do not apply the last command
        self.collision = False
        self._held = 0          # consecutive steps with the tip within arrive_mm

    # inputs ------------------------------------------------------------------------------
    def set_joint_states(self, fold_angles: np.ndarray, t: float) -> None:
        """Fold angles (N, 3) rad of ``joint_states`` received at ``t`` s."""
        self.inputs.update('joint_states',
                           np.asarray(fold_angles, float).reshape(self.n_modules, 3), t)

    def set_stiffness(self, s: np.ndarray, t: float) -> None:
        """Stiffness (3N,) of ``vsj_stiffness`` received at ``t`` s."""
        self.inputs.update('vsj_stiffness', np.asarray(s, float).reshape(3 * self.n_modules), t)

    def set_tip(self, tip_mm: np.ndarray, t: float) -> None:
        """Tip position (3,) mm of ``tip_pose`` received at ``t`` s."""
        self.inputs.update('tip_pose', np.asarray(tip_mm, float).reshape(3), t)

    def set_applied(self, command_mm: np.ndarray, t: float) -> None:
        """The command the arm applies (``tendon_<k>_command``, (3,) mm) at ``t`` s.

        The measured reference of every command; set it with the state of the same message.
        """
        a = np.asarray(command_mm, float).reshape(3)
        self.inputs.update('applied', a, t)
        tol = self.resync_tolerance_mm
        if self._unapplied.observe(a, self.last_command, t, tol, self.input_timeout):
            self._acks += 1
        if self.phase == Phase.RUNNING and self._jumped is None and \
                np.any(np.abs(a - self.d_cmd) > tol) and np.any(np.abs(a - self._d_prev) > tol):
            self._jumped = a.copy()          # latched: acted on at the next tick

    def set_collision(self, value: bool, t: float) -> None:
        """The collision flag; only one reported after our last command counts.

        As in the environment, where it is that of the equilibrium just reached.
        """
        if self._snap is None or self.inputs.updates_since(self._snap, ('tip_pose',)) >= 1:
            self.collision = bool(value)

    def set_goal(self, goal_mm: np.ndarray) -> None:
        """A new goal (3,) mm.

        Raises:
            ValueError: not finite.
        """
        g = np.asarray(goal_mm, dtype=np.float64).reshape(3)
        if not np.isfinite(g).all():
            raise ValueError('goal must be finite')
        self.goal_mm = g

    def reset(self) -> None:
        """Start over: a new episode from D = 0, after the tendons are released."""
        self.d_cmd = np.zeros(3)
        self.steps = 0
        self.phase = Phase.WAIT_READY
        self.done_reason = ''
        self.last_command = None
        self.last_action = None
        self.collision = False
        self._snap = None
        self._jumped = None
        self._held = 0
        self._clear_unapplied()

    def _clear_unapplied(self) -> None:
        """Forget the states that did not apply the last command (applied, or a new one)."""
        self._unapplied.clear()

    # state -------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Whether the episode is over (also while the tendons are released after an abort)."""
        return bool(self.done_reason)

    def status(self) -> str:
        """The phase, and the reason the episode ended (``done: collision``)."""
        return self.phase + (f': {self.done_reason}' if self.done_reason else '')

    def observation(self) -> np.ndarray:
        """The policy's observation of the latest inputs (see ``build_obs``)."""
        chords = chords_from_angles(self.inputs.get('joint_states'), self.b_ini)
        return self.build_obs(self.d_cmd, self.inputs.get('vsj_stiffness'), chords,
                              self.goal_mm, self.inputs.get('tip_pose'))

    def distance_mm(self) -> float | None:
        """Tip-goal distance of the latest tip, mm (None before the first tip)."""
        tip = self.inputs.get('tip_pose')
        return None if tip is None else float(np.linalg.norm(np.asarray(tip) - self.goal_mm))

    def finish(self, reason: str, release: bool = False) -> None:
        """End the episode with ``reason`` (and release the tendons first when ``release``)."""
        self.done_reason = reason
        if release:
            self.phase, self._after_release = Phase.RELEASING, Phase.DONE
        else:
            self.phase = Phase.DONE

    @property
    def command_unapplied(self) -> str:
        """Why the arm seems not to apply our commands, or ``''``.

        While an episode runs or the tendons are released, :data:`UNAPPLIED_STATES` states in a
        row whose applied command is not our last command (and no jump of the arm's state: the
        arm keeps the one before) mean that the arm refuses or never got it, e.g. ``sim_node``'s
        ``max_command_step`` below ``step_limit``. The controller then waits (nothing further is
        computed from a state the command did not produce), re-sends the command after
        ``unapplied_timeout`` s and ends the episode after as long again (module docstring);
        the node warns with this text.
        """
        if self.phase not in (Phase.RUNNING, Phase.RELEASING) or self.last_command is None or \
                self._unapplied.count < UNAPPLIED_STATES:
            return ''
        a = np.round(np.asarray(self.inputs.get('applied')), 2).tolist()
        nxt = ('re-sent it; the episode ends' if self._unapplied.resent else 're-sending it') + \
            f' after {self.unapplied_timeout:g} s without it'
        last = np.round(self.last_command, 2).tolist()
        return (f'the arm has not applied our last command {last} mm in '
                f'{self._unapplied.count} states (it applies {a} mm): refused (is sim_node\'s '
                f'max_command_step below step_limit {self.step_limit_mm:g} mm?) or lost; '
                f'waiting, {nxt}')

    def within_rule(self, cmd_mm: np.ndarray, applied_mm: np.ndarray) -> bool:
        """Whether the re-synchronisation rule allows sending ``cmd_mm`` now.

        The rule every command obeys (:meth:`_measured_rule`): within ``step_limit`` of the
        arm's applied command per tendon, and in ``[0, d_max]``; it leaves an allowed command as
        it is.

        Args:
            cmd_mm: the command, shape (3,), mm.
            applied_mm: the command the arm applies, shape (3,), mm.

        Returns:
            True when the rule leaves the command unchanged.
        """
        return within_rule(cmd_mm, applied_mm, self.step_limit_mm, self.d_max_mm)

    def _measured_rule(self, cmd: np.ndarray, applied: np.ndarray) -> tuple[np.ndarray, str]:
        """:func:`measured_rule` with this controller's ``step_limit`` and ``d_max``."""
        return measured_rule(cmd, applied, self.step_limit_mm, self.d_max_mm)

    @property
    def last_command_acknowledged(self) -> bool:
        """Whether the arm has reported a state of the last command (or none was sent)."""
        return self.last_command is None or self._acks >= 1

    def _in_flight(self) -> np.ndarray | None:
        """Our last command while the arm has not reported applying it (it may be on its way)."""
        if self.last_command is None or self._snap is None or self._acks >= 1:
            return None
        return self.last_command

    def _command(self, kind: str, cmd: np.ndarray, clamped: str = '',
                 reason: str = '') -> Decision:
        if self.last_command is None or \
                np.any(np.abs(cmd - self.last_command) > self.resync_tolerance_mm):
            self._clear_unapplied()     # a new command (a repeated release step is not)
        self._d_prev = self.last_command if self.last_command is not None else np.zeros(3)
        self.last_command = cmd.copy()
        self._acks = 0
        self._snap = self.inputs.snapshot()
        return Decision(kind, cmd.copy(), clamped=clamped, reason=reason)

    # the step ----------------------------------------------------------------------------
    def tick(self, now: float, ready: bool) -> Decision:
        """Decide this tick's command.

        Args:
            now: time on the inputs' clock, s.
            ready: the latest ``stiffness_ready``.

        Returns:
            The decision (see :class:`Decision`).
        """
        if self.phase == Phase.DONE:
            return Decision('done', reason=self.done_reason)
        if self.phase == Phase.RUNNING and self._jumped is not None:
            self._clear_unapplied()     # the jump's own rule: release from the new state
            self.finish(f'arm state jumped (applied {np.round(self._jumped, 2).tolist()} mm, '
                        f'commanded {np.round(self.d_cmd, 2).tolist()} mm: reset, restart '
                        f'or another publisher); releasing the tendons', release=True)
        if self.phase == Phase.RUNNING and not ready:
            self.finish('stiffness_ready turned false mid-episode (target changed or joints '
                        'left it); releasing the tendons', release=True)
        stale = self.inputs.stale(now, self.input_timeout)
        if stale:       # the arm keeps its last command; nothing is sent that was not checked
            return Decision('hold', reason='; '.join(stale))
        applied = np.asarray(self.inputs.get('applied'))
        if self.phase in (Phase.RUNNING, Phase.RELEASING) and \
                self._unapplied.due(self.unapplied_timeout):
            return self._unapplied_timed_out(applied)
        if self.phase == Phase.WAIT_READY:
            if np.any(applied > 1e-6):                   # loaded: release before anything
                self.phase, self._after_release = Phase.RELEASING, Phase.WAIT_READY
            elif not ready:
                return Decision('wait_ready', reason='stiffness_ready is not true')
            else:
                # after a release, _snap makes the first step wait for the released arm's
                # states; with nothing sent yet, it steps on the latest
                self.phase, self.d_cmd, self.steps = Phase.RUNNING, np.zeros(3), 0
                self.collision = False
                self._held = 0
                self._jumped = None
        if self.phase == Phase.RELEASING:
            return self._release(applied)
        return self._step(applied)

    def _unapplied_timed_out(self, applied: np.ndarray) -> Decision:
        """The last command was not applied for ``unapplied_timeout`` s: re-send it, or end."""
        why = self._unapplied.timed_out(self.last_command, applied, self.unapplied_timeout,
                                        self.step_limit_mm, self.d_max_mm)
        if not why:
            last = np.round(self.last_command, 2).tolist()
            a = np.round(applied, 2).tolist()
            return Decision('resend', self.last_command.copy(),
                            reason=f'the arm has not applied {last} mm in '
                                   f'{self.unapplied_timeout:g} s (it applies {a} mm); '
                                   f're-sending it once')
        before = f'; the episode had ended: {self.done_reason}' if self.done_reason else ''
        self.finish(f'{why}; holding, nothing more is sent until the next episode{before}')
        return Decision('done', reason=self.done_reason)

    def _release(self, applied: np.ndarray) -> Decision:
        if np.all(applied <= 1e-6):
            # our last command may still be on its way (e.g. sent just before a /reset): the
            # arm counts as released once two states came after it, or it was 0 itself
            if self._in_flight() is not None and np.any(self.last_command > 1e-6) and \
                    self.inputs.updates_since(self._snap, ('applied',)) < RELEASE_STATES:
                return Decision('wait_state', reason='released, waiting for the states after '
                                                     'the last command')
            if self.last_command is not None and \
                    np.any(np.abs(applied - self.last_command) > self.resync_tolerance_mm):
                # released by the arm (a reset), not by our last command, which it never
                # applied: the next step waits for states of the released arm, not for that
                self.last_command = applied.copy()
                self._acks = 0
                self._snap = self.inputs.snapshot()
                self._clear_unapplied()
            self.phase = self._after_release
            if self.phase == Phase.DONE:
                return Decision('done', reason=self.done_reason)
            return Decision('wait_ready', reason='tendons released')
        cmd = np.minimum(release_command(applied, self._in_flight(), self.step_limit_mm),
                         self.d_max_mm)
        return self._command('release', cmd, reason=f'releasing from '
                                                    f'{np.round(applied, 2).tolist()} mm')

    def _step(self, applied: np.ndarray) -> Decision:
        if self._snap is not None and self.wait_updates > 0:
            # fresh = the arm's state for our last command (it says so in the same message),
            # not merely received after it: under load, older states may still be queued
            got = min(self._acks, self.inputs.updates_since(self._snap, ('tip_pose',)))
            if got < self.wait_updates:
                return Decision('wait_state', reason=f'{got}/{self.wait_updates} states of the '
                                                     f'last command so far')
        if self.stop_on_collision and self.collision and self.steps > 0:
            self.finish('collision')
            return Decision('done', reason='collision')
        if self.arrive_steps > 0 and self.steps > 0:
            self._held = held_within(self._held, self.distance_mm(), self.arrive_mm)
            if self._held >= self.arrive_steps:
                self.finish('arrived')
                return Decision('done', reason='arrived')
        obs = self.observation()
        a = np.clip(np.asarray(self.act(obs), dtype=np.float64).reshape(3), -1.0, 1.0)
        if not np.isfinite(a).all():
            return Decision('hold', reason='policy returned NaN')
        want = self.d_cmd + self.action_max_mm * a
        cmd, clamped = clamp_command(want, self.d_cmd, self.step_limit_mm, self.d_max_mm)
        # the re-synchronisation rule: never more than step_limit from the applied command
        safe, what = self._measured_rule(cmd, applied)
        for w in what.split(','):
            if w and w not in clamped.split(','):
                clamped = ','.join([c for c in (clamped, w) if c])
        if self.guard is not None:
            chords = chords_from_angles(self.inputs.get('joint_states'), self.b_ini)
            guarded = np.asarray(self.guard(self.d_cmd, safe, chords, self.inputs.get('tip_pose'),
                                            self.inputs.get('vsj_stiffness'), self.goal_mm),
                                 dtype=np.float64).reshape(3)
            if np.any(np.abs(guarded - safe) > 1e-12):
                clamped = ','.join([c for c in (clamped, 'guard') if c])
            safe = guarded
        self.last_obs, self.last_action = obs, a
        self.d_cmd = safe
        self.steps += 1
        if self.max_steps > 0 and self.steps >= self.max_steps:
            self.finish('max_steps')
        return self._command('command', safe, clamped=clamped, reason=f'step {self.steps}')
