"""The re-synchronisation and release rule of every tendon command sender (no rclpy).

Used by :class:`origami_ros.control.policy_controller.PolicyController` (episodes and their
releases) and :class:`origami_ros.control.goal_flow.GoalFlow` (the any-goal release).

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
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['clamp_command', 'release_command', 'measured_rule', 'within_rule', 'UnappliedWatch',
           'RELEASE_STATES', 'UNAPPLIED_STATES']


def clamp_command(d_new: np.ndarray, d_prev: np.ndarray | None, step_limit: float, d_max: float,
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


def release_command(applied_mm: np.ndarray, last_mm: np.ndarray | None,
                    step_mm: float) -> np.ndarray:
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
    :class:`origami_ros.control.goal_flow.GoalFlow` (the any-goal release), so both end in the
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

    def observe(self, applied_mm: np.ndarray, last_mm: np.ndarray | None, t: float,
                tolerance_mm: float, gap_s: float) -> bool:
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

    def timed_out(self, last_mm: np.ndarray, applied_mm: np.ndarray, timeout_s: float,
                  step_limit_mm: float, d_max_mm: float) -> str:
        """Once :meth:`due`: re-send the last command (``''``), or give up (the reason).

        The one re-send rule of every sender: the last command is re-sent once, if the
        re-synchronisation rule allows it against the latest applied command
        (:func:`within_rule`); otherwise, or the second time, the sender gives up and holds.

        Args:
            last_mm: the last command sent, shape (3,), mm.
            applied_mm: the command the arm applies, shape (3,), mm.
            timeout_s: the timeout, s.
            step_limit_mm: the step limit, mm.
            d_max_mm: the top of the range ``[0, d_max]``, mm.

        Returns:
            ``''``: re-send it now; else the ``command_unapplied: ...`` reason
            (:meth:`give_up_reason`).
        """
        if self.resend_or_give_up(within_rule(last_mm, applied_mm, step_limit_mm, d_max_mm)):
            return ''
        return self.give_up_reason(last_mm, applied_mm, timeout_s, step_limit_mm)

    def give_up_reason(self, last_mm: np.ndarray, applied_mm: np.ndarray, timeout_s: float,
                       step_limit_mm: float) -> str:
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


def measured_rule(cmd_mm: np.ndarray, applied_mm: np.ndarray, step_limit_mm: float,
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


def within_rule(cmd_mm: np.ndarray, applied_mm: np.ndarray, step_limit_mm: float,
                d_max_mm: float) -> bool:
    """Whether the re-synchronisation rule allows sending ``cmd_mm`` now (arguments as there).

    Within ``step_limit`` of the arm's applied command per tendon, and in ``[0, d_max]``:
    :func:`measured_rule` leaves an allowed command as it is; True when it does.
    """
    cmd = np.asarray(cmd_mm, dtype=np.float64).reshape(3)
    return bool(np.all(np.abs(measured_rule(cmd, applied_mm, step_limit_mm, d_max_mm)[0] - cmd)
                       <= 1e-9))
