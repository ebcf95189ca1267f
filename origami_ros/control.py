"""ROS-free logic of the policy node and the stiffness scheduler, unit-tested without ROS.

``policy_node`` is thin glue around :class:`PolicyController`, ``stiffness_scheduler`` around
:class:`StiffnessGate`: the nodes feed them the latest inputs with their receive times and
publish what their ``tick`` decides. Units here are the model's (mm, rad, model stiffness); the
nodes convert at the ROS boundary (m).

One policy step mirrors one step of the training/evaluation environment
(:class:`origami_ros.envs.core.ReachCore`): the observation is built from the controller's own
*commanded* displacements ``D`` (starting at 0, the straight arm), the measured stiffness, the
chords ``b = b_ini cos(gamma / 2)`` of the measured fold angles, the goal and the measured tip;
the action ``a`` in ``[-1, 1]^3`` changes the command by ``a * action_max_mm``, which is then
clamped to the step limit and to ``[0, d_max]``.

Re-synchronisation rule (safety): the arm reports the command it applies
(``tendon_<k>_command`` in ``joint_states``: the motor setpoint the state was solved for,
acknowledged in the same message as that state; the tendon's own
displacement in ``joint_states`` is less whenever a motor stalls at the force limit or a tendon
is slack, by up to ~90 mm in normal episodes, so it cannot be the reference). Every command the
controller sends is within ``step_limit`` of the latest applied command, per tendon. While an
episode runs, *every* applied command received is checked (not only the latest at a tick): one
that differs from both our last command and the one before by more than ``resync_tolerance``
means the arm's state jumped (a reset, a restarted simulator, another publisher). The jump is
latched, so a transient one counts too: after a ``/reset`` the arm reports 0, and a command that
was already in flight can bring it back to our last command a moment later, which the latest
state alone would not show. At the next tick the episode ends (``done_reason`` says why) and the
tendons are released, ``step_limit`` per step from the latest applied command, and within
``step_limit`` of our last command too while the arm has not reported it (it may still be on its
way: :func:`release_command`); no policy step is ever computed from a state older than a jump.
(In a running episode only those two values are legitimate: with ``wait_updates`` >= 1 the
next command is sent only after states of the last one, and states arrive in order, so no
older one can follow.) An episode always starts from released tendons: a controller that finds
the arm loaded (a restarted policy node) first releases it. Losing ``stiffness_ready``
mid-episode (a new stiffness target, which the scheduler may only apply to
released tendons, or joints that left their target) also ends the episode and releases the
tendons, so the scheduler can go on. Stale inputs: nothing is sent (the arm keeps its last
command).

A command the arm does not apply (refused, e.g. ``sim_node``'s ``max_command_step`` below
``step_limit``, or lost) must not stall the episode for ever. While an episode runs or the tendons
are released, fresh states that keep reporting another applied command than our last one for
``unapplied_timeout`` s make the controller re-send that command once (decision ``resend``), but
only if the re-synchronisation rule still allows it against the latest applied command (within
``step_limit`` of it and in ``[0, d_max]``: :meth:`PolicyController.within_rule`). Still not
applied ``unapplied_timeout`` s after that (or not allowed), the episode ends with ``done_reason``
``command_unapplied: ...`` and the controller *holds*: nothing more is sent, not even a release
(the arm refuses or loses commands, and a release moves it too), until
:meth:`PolicyController.reset` starts the next episode in the usual way (the node's
``~/restart``, or a new goal in any-goal mode). That episode starts by releasing the tendons from
the applied command, under the same rule, so an arm that still refuses ends it the same way. The
time is measured on the states' receive times, from the first such state (or the first after a
gap longer than ``input_timeout``): it is the evidence of states that arrive, not the absence of
states, which is the stale-input hold above; a jump of the arm's state has its own rule and
restarts the count. A state that applies the command (a lost command that arrived after all)
clears the count, and the episode goes on.

Phases (:class:`Phase`) and decisions of :meth:`PolicyController.tick` (:class:`Decision`):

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

import json
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from origami_ros.thermal import temperature_for_stiffness

__all__ = ['chords_from_angles', 'parse_joint_states', 'parse_applied_command', 'tendon_state',
           'clamp_command', 'release_command', 'UnappliedWatch', 'measured_rule',
           'InputTracker', 'Phase', 'Decision', 'PolicyController', 'GateStatus',
           'StiffnessGate', 'read_checkpoint_design', 'check_checkpoint_arm',
           'load_design_stiffness']

_VSJ = re.compile(r'^vsj_(\d+)_([123])$')


# ------------------------------------------------------------------------------------------
# message contents -> model quantities
# ------------------------------------------------------------------------------------------

def chords_from_angles(gamma, b_ini: float) -> np.ndarray:
    """Chords ``b = b_ini cos(gamma / 2)`` (mm) of fold angles ``gamma`` (rad), same shape."""
    return float(b_ini) * np.cos(0.5 * np.asarray(gamma, dtype=np.float64))


def parse_joint_states(names: Sequence[str], positions: Sequence[float],
                       n_modules: int) -> tuple[np.ndarray, np.ndarray]:
    """Tendon displacements and fold angles of a JointState, matched by name.

    Joints ``tendon_1..3`` and ``vsj_<module>_<face>``, so the order in the message does not
    matter.

    Args:
        names: the message's ``name``.
        positions: its ``position``.
        n_modules: N.

    Returns:
        ``(tendon displacements (3,) as given, fold angles (N, 3) rad)``.

    Raises:
        ValueError: saying what is wrong (missing joint, length mismatch, NaN/infinity, fold
            angle outside [0, pi]).
    """
    names = list(names)
    pos = np.asarray(list(positions), dtype=np.float64)
    if len(names) != pos.size:
        raise ValueError(f'{len(names)} names but {pos.size} positions')
    idx = {nm: i for i, nm in enumerate(names)}
    tendons = np.empty(3)
    for k in range(3):
        i = idx.get(f'tendon_{k + 1}')
        if i is None:
            raise ValueError(f'no joint tendon_{k + 1}')
        tendons[k] = pos[i]
    gamma = np.empty((n_modules, 3))
    missing = []
    for j in range(n_modules):
        for k in range(3):
            i = idx.get(f'vsj_{j + 1}_{k + 1}')
            if i is None:
                missing.append(f'vsj_{j + 1}_{k + 1}')
                continue
            gamma[j, k] = pos[i]
    if missing:
        more = [nm for nm in names if _VSJ.match(nm)]
        extra = f' (the message has {len(more)} VSJs: another arm?)' if more else ''
        raise ValueError(f'missing joint(s) {", ".join(missing[:4])}'
                         f'{", ..." if len(missing) > 4 else ""}{extra}')
    if not (np.isfinite(tendons).all() and np.isfinite(gamma).all()):
        raise ValueError('NaN or infinity in positions')
    if np.any(gamma < -1e-9) or np.any(gamma > math.pi + 1e-9):
        raise ValueError('fold angle outside [0, pi] rad')
    return tendons, np.clip(gamma, 0.0, math.pi)


def parse_applied_command(names: Sequence[str], positions: Sequence[float],
                          d_max: float | None = None) -> np.ndarray:
    """The command the arm applies (``tendon_<k>_command`` joints of a JointState), as given.

    An applied command outside ``[0, d_max]`` is bad input: no command can then be both in the
    range and within the step limit of it (the re-synchronisation rule).

    Args:
        names: joint names.
        positions: joint positions.
        d_max: the commands' range ``[0, d_max]``, the message's units (m); None: only
            negative values are refused.

    Returns:
        The applied command, shape (3,), in the message's units (m).

    Raises:
        ValueError: a joint is missing, not finite or outside ``[0, d_max]``.
    """
    idx = {nm: i for i, nm in enumerate(names)}
    out = np.empty(3)
    for k in range(3):
        i = idx.get(f'tendon_{k + 1}_command')
        if i is None or i >= len(positions):
            raise ValueError(f'no joint tendon_{k + 1}_command (the command the arm applies)')
        out[k] = positions[i]
    if not np.isfinite(out).all():
        raise ValueError('NaN or infinity in tendon_<k>_command')
    tol = 1e-9                          # m: a command in range, after a float round trip
    hi = math.inf if d_max is None else float(d_max)
    bad = [k + 1 for k in range(3) if out[k] < -tol or out[k] > hi + tol]
    if bad:
        rng = '[0, inf)' if d_max is None else f'[0, {hi:g}]'
        raise ValueError(f'tendon_<k>_command {np.round(out, 6).tolist()} outside {rng} '
                         f'(tendon(s) {bad})')
    return np.clip(out, 0.0, hi)


def clamp_command(d_new, d_prev, step_limit: float, d_max: float,
                  label: str = 'step') -> tuple[np.ndarray, str]:
    """Clamp a new command to ``d_prev +- step_limit`` and to ``[0, d_max]`` (same units).

    Returns ``(clamped, what)`` where ``what`` is ``''`` (nothing clamped), or names what bit:
    ``label`` (the step limit around ``d_prev``; ``'step'`` by default) and/or ``'range'`` (the
    displacement range), comma separated. NaN entries fall back to ``d_prev`` (``'nan'``).
    """
    d_new = np.asarray(d_new, dtype=np.float64).reshape(3)
    d_prev = np.asarray(d_prev, dtype=np.float64).reshape(3)
    what = []
    finite = np.isfinite(d_new)
    if not finite.all():
        what.append('nan')
    d = np.where(finite, d_new, d_prev)
    s = np.clip(d, d_prev - step_limit, d_prev + step_limit)
    if np.any(np.abs(s - d) > 1e-12):
        what.append(label)
    out = np.clip(s, 0.0, d_max)
    if np.any(np.abs(out - s) > 1e-12):
        what.append('range')
    return out, ','.join(what)


#: States after our last non-zero command before a released arm counts as released (the
#: command may still be on its way to the arm).
RELEASE_STATES = 2

#: States in a row that do not apply our last command before the arm counts as not applying it
#: (:attr:`PolicyController.command_unapplied`): 0.5 s of ``sim_node`` at 50 Hz, where a
#: command normally shows within one or two states.
UNAPPLIED_STATES = 25


def release_command(applied_mm, last_mm, step_mm: float) -> np.ndarray:
    """The next command towards released tendons, within the step limit of the arm.

    Per tendon, ``step_mm`` below the larger of the applied command and our last command, when
    that is within ``step_mm`` of both (the last command may still be on its way to the arm:
    whichever of the two the arm holds when this one arrives, it moves at most ``step_mm``);
    otherwise (the arm's state jumped away from our last command) ``step_mm`` below the applied
    command. Never below 0.

    Args:
        applied_mm: the command the arm applies, shape (3,), mm.
        last_mm: our last command, shape (3,), mm, or None when none was sent.
        step_mm: the step limit, mm.

    Returns:
        The command, shape (3,), mm, in ``[0, max(applied, last)]``.
    """
    a = np.maximum(np.asarray(applied_mm, dtype=np.float64).reshape(3), 0.0)
    down = a - step_mm
    if last_mm is not None:
        last = np.asarray(last_mm, dtype=np.float64).reshape(3)
        both = np.abs(a - last) <= 2.0 * step_mm + 1e-9
        down = np.where(both, np.maximum(a, last) - step_mm, down)
    return np.maximum(down, 0.0)


class UnappliedWatch:
    """The timer of a command the arm does not apply (module docstring), for any sender.

    Shared by :class:`PolicyController` (episodes and their releases) and
    :class:`origami_ros.design.reconfigure.GoalFlow` (the any-goal release), so both end in the
    same defined state: fresh states that keep reporting another applied command than the last
    one sent for ``timeout`` s make the sender re-send it once (:meth:`resend_or_give_up`), and
    as long again after that, give up. Times are the states' receive times, s; a gap longer than
    the input timeout restarts the count (missing states are a stale-input hold, not evidence).

    Attributes:
        count: states in a row that did not apply the last command.
        since: receive time of the first of them, s (None: none).
        latest: receive time of the latest of them, s.
        resent: the last command was re-sent once already.
    """

    def __init__(self) -> None:
        """Nothing seen yet."""
        self.clear()

    def clear(self) -> None:
        """Forget the states that did not apply the last command (applied, or a new one)."""
        self.count = 0
        self.since: float | None = None
        self.latest = -math.inf
        self.resent = False

    def observe(self, applied_mm, last_mm, t: float, tolerance_mm: float,
                gap_s: float) -> bool:
        """Count one state.

        Args:
            applied_mm: the command the state says the arm applies, shape (3,), mm.
            last_mm: the last command sent, shape (3,), mm, or None (nothing is counted).
            t: the state's receive time, s.
            tolerance_mm: the applied command matches the last one within this, mm.
            gap_s: a longer gap since the previous such state restarts the count, s.

        Returns:
            True when the state applies the last command (the count is cleared).
        """
        if last_mm is None:
            return False
        a = np.asarray(applied_mm, dtype=np.float64).reshape(3)
        if np.all(np.abs(a - np.asarray(last_mm, dtype=np.float64)) <= tolerance_mm):
            self.clear()
            return True
        self.count += 1
        if self.since is None or t - self.latest > gap_s:
            self.since = float(t)       # the first, or the first after a gap
        self.latest = float(t)
        return False

    def due(self, timeout_s: float) -> bool:
        """Whether states have not applied the last command for ``timeout_s`` s."""
        return self.since is not None and self.latest - self.since >= timeout_s

    def resend_or_give_up(self, allowed: bool) -> bool:
        """Once :meth:`due`: True to re-send the last command (once, if ``allowed``), else False.

        Args:
            allowed: the re-synchronisation rule allows the re-send against the latest applied
                command (:meth:`PolicyController.within_rule`, :func:`measured_rule`).

        Returns:
            True: re-send it now (its own states are counted from now on); False: give up.
        """
        if not self.resent and allowed:
            self.resent = True
            self.since, self.latest = None, -math.inf
            return True
        return False

    def give_up_reason(self, last_mm, applied_mm, timeout_s: float, step_limit_mm: float) -> str:
        """The ``command_unapplied: ...`` reason of giving up (after :meth:`resend_or_give_up`).

        Args:
            last_mm: the command that was not applied, shape (3,), mm.
            applied_mm: the command the arm applies, shape (3,), mm.
            timeout_s: the timeout, s.
            step_limit_mm: the step limit, mm.

        Returns:
            The reason, naming both commands and why no (further) re-send was made.
        """
        last = np.round(np.asarray(last_mm, dtype=np.float64), 2).tolist()
        a = np.round(np.asarray(applied_mm, dtype=np.float64), 2).tolist()
        why = ('nor after re-sending it' if self.resent else
               f'and re-sending it is not allowed (more than step_limit '
               f'{step_limit_mm:g} mm from the applied command, or out of range)')
        return (f'command_unapplied: the arm did not apply {last} mm in {timeout_s:g} s, {why} '
                f'(it applies {a} mm: refused, e.g. sim_node\'s max_command_step below '
                f'step_limit, or lost)')


def measured_rule(cmd_mm, applied_mm, step_limit_mm: float,
                  d_max_mm: float) -> tuple[np.ndarray, str]:
    """The re-synchronisation rule: ``cmd`` clamped to ``applied +- step_limit``, then the range.

    :func:`clamp_command` around the applied command, its step clamp named ``'measured'`` (the
    node's warnings tell the two apart). With the applied command in ``[0, d_max]``
    (:func:`parse_applied_command`) the range clamp keeps the step rule.

    Args:
        cmd_mm: the command, shape (3,), mm.
        applied_mm: the command the arm applies, shape (3,), mm.
        step_limit_mm: the step limit, mm.
        d_max_mm: the top of the range ``[0, d_max]``, mm.

    Returns:
        ``(command (3,) mm, what)``: ``what`` names the clamps that bit (``'measured'``,
        ``'range'``, comma separated, and ``'nan'`` for a NaN entry, which falls back to the
        applied command; ``''``: none).
    """
    return clamp_command(cmd_mm, applied_mm, step_limit_mm, d_max_mm, label='measured')


# ------------------------------------------------------------------------------------------
# input bookkeeping
# ------------------------------------------------------------------------------------------

class InputTracker:
    """Latest value, receive time and update count of each named input."""

    def __init__(self, names: Sequence[str]):
        self.names = list(names)
        self.values: dict[str, object] = {}
        self.times: dict[str, float] = {}
        self.counts: dict[str, int] = dict.fromkeys(self.names, 0)

    def update(self, name: str, value, t: float) -> None:
        """Input ``name`` received ``value`` at ``t`` s."""
        self.values[name] = value
        self.times[name] = float(t)
        self.counts[name] = self.counts.get(name, 0) + 1

    def get(self, name: str):
        """The latest value of ``name`` (None before the first)."""
        return self.values.get(name)

    def age(self, name: str, now: float) -> float:
        """Seconds since ``name`` was last received (infinity: never)."""
        t = self.times.get(name)
        return math.inf if t is None else now - t

    def stale(self, now: float, timeout: float, names: Sequence[str] | None = None) -> list[str]:
        """Descriptions of the inputs that are missing or older than ``timeout`` s.

        Of ``names`` (default all); empty when all are fresh.
        """
        out = []
        for n in (self.names if names is None else names):
            a = self.age(n, now)
            if math.isinf(a):
                out.append(f'{n} never received')
            elif a > timeout:
                out.append(f'{n} is {a:.2f} s old')
        return out

    def snapshot(self) -> dict[str, int]:
        """The update counts now (for :meth:`updates_since`)."""
        return dict(self.counts)

    def updates_since(self, snap: dict[str, int], names: Sequence[str]) -> int:
        """Smallest number of updates of ``names`` since ``snap``."""
        return min(self.counts.get(n, 0) - snap.get(n, 0) for n in names)


# ------------------------------------------------------------------------------------------
# controller
# ------------------------------------------------------------------------------------------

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
            :meth:`origami_ros.safety_shield.CommandGuard.filter_one`: shield and terminal
            corrector on the nominal model); None: the policy's command as it is. Its command
            lies, per tendon, between ``d_cmd`` and the clamped one, so the rules above hold.
    """

    act: Callable[[np.ndarray], np.ndarray]
    build_obs: Callable[..., np.ndarray]
    n_modules: int
    goal_mm: np.ndarray
    b_ini: float
    action_max_mm: float = 5.0
    step_limit_mm: float = 5.0
    d_max_mm: float = 170.0
    max_steps: int = 100
    input_timeout: float = 0.5
    wait_updates: int = 2
    stop_on_collision: bool = True
    resync_tolerance_mm: float = 0.1
    unapplied_timeout: float = 1.0
    guard: Callable[..., np.ndarray] | None = None
    d_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    steps: int = 0
    phase: str = Phase.WAIT_READY
    done_reason: str = ''
    last_command: np.ndarray | None = None
    last_action: np.ndarray | None = None
    last_obs: np.ndarray | None = None

    STATE = ('joint_states', 'vsj_stiffness', 'tip_pose', 'applied')

    def __post_init__(self):
        self.goal_mm = np.asarray(self.goal_mm, dtype=np.float64).reshape(3)
        self.inputs = InputTracker(self.STATE)
        self._snap: dict[str, int] | None = None
        self._acks = 0          # states acknowledging the last command (applied == it)
        self._after_release = Phase.WAIT_READY
        self._d_prev = np.zeros(3)
        self._jumped: np.ndarray | None = None   # the first applied command that jumped
        self._unapplied = UnappliedWatch()   # states that do not apply the last command
        self.collision = False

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

    def set_goal(self, goal_mm) -> None:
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

    def within_rule(self, cmd_mm, applied_mm) -> bool:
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
        cmd = np.asarray(cmd_mm, dtype=np.float64).reshape(3)
        return bool(np.all(np.abs(self._measured_rule(cmd, applied_mm)[0] - cmd) <= 1e-9))

    def _measured_rule(self, cmd: np.ndarray, applied) -> tuple[np.ndarray, str]:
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
                self._jumped = None
        if self.phase == Phase.RELEASING:
            return self._release(applied)
        return self._step(applied)

    def _unapplied_timed_out(self, applied: np.ndarray) -> Decision:
        """The last command was not applied for ``unapplied_timeout`` s: re-send it, or end."""
        if self._unapplied.resend_or_give_up(self.within_rule(self.last_command, applied)):
            last = np.round(self.last_command, 2).tolist()
            a = np.round(applied, 2).tolist()
            return Decision('resend', self.last_command.copy(),
                            reason=f'the arm has not applied {last} mm in '
                                   f'{self.unapplied_timeout:g} s (it applies {a} mm); '
                                   f're-sending it once')
        why = self._unapplied.give_up_reason(self.last_command, applied, self.unapplied_timeout,
                                             self.step_limit_mm)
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


# ------------------------------------------------------------------------------------------
# the stiffness scheduler's gate
# ------------------------------------------------------------------------------------------

def tendon_state(names: Sequence[str], positions: Sequence[float],
                 efforts: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Tendon displacements and tensions from a JointState, matched by name.

    Args:
        names: joint names (``tendon_1..3`` are used; order free).
        positions: positions, m for tendons.
        efforts: efforts, tension for tendons.

    Returns:
        ``(displacement (3,) m, tension (3,))``.

    Raises:
        ValueError: a tendon is missing or has no finite position and effort.
    """
    idx = {nm: i for i, nm in enumerate(names)}
    pos, eff = list(positions), list(efforts)
    disp, ten = np.empty(3), np.empty(3)
    for k in range(3):
        nm = f'tendon_{k + 1}'
        i = idx.get(nm)
        if i is None:
            raise ValueError(f'no joint {nm}')
        d = pos[i] if i < len(pos) else math.nan
        t = eff[i] if i < len(eff) else math.nan
        if not (math.isfinite(d) and math.isfinite(t)):
            raise ValueError(f'no finite position/effort for {nm}')
        disp[k], ten[k] = d, t
    return disp, ten


@dataclass
class GateStatus:
    """What :meth:`StiffnessGate.tick` decided.

    Attributes:
        publish_setpoints: publish :attr:`StiffnessGate.setpoints` now.
        ready: the readiness to publish (None: not decided yet, publish nothing).
        waiting: why a new target waits (empty when it does not).
        waiting_kind: ``no_joint_states``, ``unknown`` or ``loaded`` (a stable warning key).
    """

    publish_setpoints: bool = False
    ready: bool | None = None
    waiting: str = ''
    waiting_kind: str = ''


@dataclass
class StiffnessGate:
    """The stiffness scheduler's rules, without ROS (``stiffness_scheduler`` is its glue).

    * A new target is turned into heater setpoints (inverse thermoplastic curve). They are
      applied only while the tendons are released (no tension above ``load_threshold`` and no
      displacement above ``displacement_threshold`` in a fresh ``joint_states``), unless the
      joints already meet the target: then applying it changes nothing and it is applied at
      once, readiness kept (a restarted scheduler re-applying the running design, or a new
      target equal to the current stiffness).
    * Readiness: undecided (nothing published) until the first stiffness reading or
      ``startup_timeout`` after start; true once every VSJ stayed within ``tolerance`` of the
      applied target for ``settle_time``; false while a target waits, while the stiffness is
      outside the tolerance, or when it is stale. An undecided gate whose joints are within
      tolerance stays undecided until settled, so a restart never publishes a false readiness
      for a target the joints meet.

    Args:
        n_vsj: number of VSJs (3N).
        thermal_params: the thermoplastic curve and safe setpoint range.
        tolerance: stiffness tolerance.
        settle_time: s within tolerance before ready.
        load_threshold: tension above which a tendon carries load.
        displacement_threshold: displacement (m) above which a tendon is not released.
        input_timeout: s after which an input is stale.
        startup_timeout: s after ``start`` during which a missing stiffness reading leaves the
            readiness undecided.
        start: the gate's start time, s.
    """

    n_vsj: int
    thermal_params: Any
    tolerance: float = 0.05
    settle_time: float = 1.0
    load_threshold: float = 1e-3
    displacement_threshold: float = 5e-4
    input_timeout: float = 1.0
    startup_timeout: float = 10.0
    start: float = 0.0
    target: np.ndarray | None = None
    setpoints: np.ndarray | None = None
    applied: bool = False
    pending: bool = False
    ready: bool | None = None

    def __post_init__(self):
        self._within_since: float | None = None
        self._tendons: tuple[np.ndarray, np.ndarray] | None = None
        self._tendons_t = -math.inf
        self._stiff: np.ndarray | None = None
        self._stiff_t = -math.inf

    # inputs ------------------------------------------------------------------------------
    def set_tendons(self, displacement_m: np.ndarray, tension: np.ndarray, t: float) -> None:
        """Tendon displacements (3,) m and tensions (3,) of a ``joint_states`` at ``t`` s."""
        self._tendons = (np.asarray(displacement_m, float), np.asarray(tension, float))
        self._tendons_t = t

    def set_stiffness(self, s: np.ndarray, t: float) -> None:
        """Measured stiffness (3N,) at ``t`` s."""
        self._stiff, self._stiff_t = np.asarray(s, float).reshape(self.n_vsj), t

    def meets(self, target: np.ndarray, now: float) -> bool:
        """Whether a fresh stiffness reading is within tolerance of ``target``."""
        return self._stiff is not None and now - self._stiff_t <= self.input_timeout and \
            bool(np.all(np.abs(self._stiff - target) <= self.tolerance))

    def set_target(self, target: np.ndarray, now: float) -> bool:
        """A new target (3N,); returns False when it equals the current one (within 1e-9).

        Raises:
            ValueError: a stiffness outside the thermoplastic's range.
        """
        target = np.asarray(target, float).reshape(self.n_vsj)
        if self.target is not None and np.allclose(target, self.target, rtol=0, atol=1e-9):
            return False
        pr = self.thermal_params
        self.setpoints = np.clip(temperature_for_stiffness(target, pr), pr.setpoint_min,
                                 pr.setpoint_max)
        self.target = target.copy()
        self.applied = False
        self.pending = True
        if not self.meets(self.target, now):
            self._within_since = None
            if self.ready is not None:          # decided: a target not met drops readiness
                self.ready = False
        return True

    def tendon_load(self, now: float) -> tuple[bool | None, str]:
        """``(loaded, description)``; ``loaded`` is None when unknown (no or stale data)."""
        if self._tendons is None:
            return None, 'no joint_states received yet'
        age = now - self._tendons_t
        if age > self.input_timeout:
            return None, f'joint_states is stale ({age:.1f} s old)'
        disp, ten = self._tendons
        lt, dt = self.load_threshold, self.displacement_threshold
        loaded = [k + 1 for k in range(3) if ten[k] > lt or disp[k] > dt]
        desc = (f'tendon tension {np.round(ten, 4).tolist()} (threshold {lt:g}), '
                f'displacement {np.round(disp * 1e3, 2).tolist()} mm (threshold '
                f'{dt * 1e3:g} mm)')
        return (True, f'tendon(s) {loaded} loaded: {desc}') if loaded else (False, desc)

    # the decision ------------------------------------------------------------------------
    def tick(self, now: float) -> GateStatus:
        """Apply a waiting target when allowed and update the readiness.

        Args:
            now: time on the inputs' clock, s.

        Returns:
            What to publish (see :class:`GateStatus`).
        """
        out = GateStatus()
        if self.pending:
            met = self.meets(self.target, now)
            loaded, desc = self.tendon_load(now)
            if met or loaded is False:
                self.pending, self.applied = False, True
                out.publish_setpoints = True
                if not met:
                    self._within_since = None
            else:
                out.waiting = (f'waiting to change stiffness: stiffness may only change while '
                               f'the tendons are released; {desc}')
                out.waiting_kind = 'no_joint_states' if self._tendons is None else \
                    ('unknown' if loaded is None else 'loaded')
        self.ready = self._readiness(now)
        out.ready = self.ready
        return out

    def _readiness(self, now: float) -> bool | None:
        undecided = self.ready is None
        early = undecided and self._stiff is None and now - self.start < self.startup_timeout
        if self.target is None:
            return None if early else False
        if self._stiff is None or now - self._stiff_t > self.input_timeout:
            self._within_since = None
            return None if early else False
        if self.pending:
            return None if undecided and self.meets(self.target, now) else False
        if np.all(np.abs(self._stiff - self.target) <= self.tolerance):
            if self._within_since is None:
                self._within_since = now
            if now - self._within_since >= self.settle_time:
                return True
            return None if undecided else self.ready
        self._within_since = None
        return False


# ------------------------------------------------------------------------------------------
# checkpoint metadata (cheap: no torch import)
# ------------------------------------------------------------------------------------------

def read_design_json(path) -> dict:
    """A checkpoint's ``design.json``; ``path`` is the file or its checkpoint directory.

    Raises ``OSError`` (missing) or ``ValueError`` (not a JSON object) with a clear text.
    """
    p = Path(path).expanduser()
    f = p / 'design.json' if p.is_dir() else p
    if not f.is_file():
        if not p.exists():
            raise OSError(f'checkpoint directory {p} does not exist')
        raise OSError(f'checkpoint {p} has no design.json (not a checkpoint directory?)')
    try:
        d = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f'{f}: design.json is not valid JSON: {e}') from None
    if not isinstance(d, dict):
        raise ValueError(f'{f}: design.json is not a JSON object')
    return d


def load_design_stiffness(path) -> np.ndarray:
    """Stiffness array of a checkpoint design.

    Args:
        path: ``design.json`` or the checkpoint directory holding it.

    Returns:
        The design's stiffness values, shape (3N,), model units.

    Raises:
        OSError: the file is missing.
        KeyError: it has no ``stiffness``.
        ValueError: the stiffness is empty or not finite numbers.
    """
    data = read_design_json(path)
    p = Path(path).expanduser()
    if 'stiffness' not in data:
        raise KeyError(f"design file {p} has no key 'stiffness'")
    s = np.asarray(data['stiffness'], dtype=float).reshape(-1)
    if s.size == 0 or not np.isfinite(s).all():
        raise ValueError(f"design file {p}: 'stiffness' must be finite numbers")
    return s


def read_checkpoint_design(path) -> dict:
    """``design.json`` of a checkpoint directory (``OSError``/``ValueError`` with a clear text)."""
    p = Path(path).expanduser()
    if not p.is_dir():
        raise OSError(f'checkpoint directory {p} does not exist')
    d = read_design_json(p)
    for k in ('n_modules', 'obs_size', 'task', 'stiffness'):
        if k not in d:
            raise ValueError(f"checkpoint {p}: design.json has no '{k}'")
    return d


def check_checkpoint_arm(design: dict, n_modules: int, obs_size: int, path='') -> None:
    """Raise ``ValueError`` if a checkpoint was trained for another arm."""
    where = f'checkpoint {path}' if path else 'checkpoint'
    if int(design['n_modules']) != int(n_modules):
        raise ValueError(f'{where} was trained for a {design["n_modules"]}-module arm, but this '
                         f'arm has n_modules = {n_modules}; use a checkpoint trained for '
                         f'{n_modules} modules or set n_modules to {design["n_modules"]}')
    if int(design['obs_size']) != int(obs_size):
        raise ValueError(f'{where} expects observations of size {design["obs_size"]}, the '
                         f'{n_modules}-module arm gives {obs_size}')
    s = np.asarray(design['stiffness'], dtype=np.float64).reshape(-1)
    if s.size != 3 * int(n_modules):
        raise ValueError(f'{where}: its design has {s.size} stiffnesses, the {n_modules}-module '
                         f'arm has {3 * int(n_modules)} VSJs')
