"""The command guard's terminal precision corrector (no rclpy).

**Precision corrector** (:class:`CorrectorSettings`): once the measured tip is within
``radius_mm`` of the goal (or within ``release_factor * radius_mm`` while the policy idles,
its proposals moving no tendon more than ``idle_step_mm`` for ``idle_steps`` steps), the
policy's proposal is replaced by a damped-least-squares step on the *measured* tip error,
``dD = gain J^T (J J^T + lambda^2 I)^-1 (goal - tip)``, with ``J = d tip / d D`` by implicit
differentiation (:func:`origami_ros.model.sensitivity.tip_jacobian`) at the *measured* arm:
its chords, with the tendon modes read from them (:func:`measured_equilibrium`: kinematics
and the statics of :func:`measured_tensions`), and the nominal stiffness (``jacobian:
nominal``: at the nominal model's equilibrium of the current command, the older corrector).
Once engaged it keeps the arm out to ``release_factor * radius_mm``. With ``trust_region``
each step is judged by the measured error it gave: one that did not reduce it is undone and
the step bound halves, one that did doubles it (up to ``step_limit_mm``), and below
``min_step_mm`` the best command is held, so the approach never ends further from the goal
than the best point it measured. The step is scaled down as a whole so no tendon moves more
than the bound (at most ``step_limit_mm``), then kept in ``[0, d_max]``; a tendon that the
step would push past a limit (a stalled one pulling, a slack one releasing, one at 0 or
``d_max`` leaving the range) is left out and the step solved again with the others (an active
set: the clipped full step need not reduce the error, and at a range end it held an arm
3.7 mm short of a 1.1 mm bounded optimum); inside
``deadband_mm`` it holds. The per-arm state of an approach starts afresh when the goal
changes or the current command is not what the guard sent last (a new episode). Where no
tendon moves the tip to first order (``J = 0``: every chord on a bound, e.g. the straight arm) the
policy's step is kept. With the measured tip in the loop it converges despite stiffness error as
long as ``J`` points the right way (a fixed-point iteration with contraction ``|I -
gain J_true J_nom^+|``), which ``test/unit/test_safety_shield.py`` checks on an arm whose true
stiffness is not the nominal.
"""
from __future__ import annotations

import numpy as np

from origami_ros.guard.settings import CorrectorSettings
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.sensitivity import chord_gradient, tip_jacobian
from origami_ros.model.solver import SLACK, STALL, TAUT

__all__ = ['Corrector', 'measured_tensions', 'measured_equilibrium']

# a tendon this far (mm) short of its command counts as stalled when the measured chords also
# say it pulls near the force limit (measured_equilibrium)
STALL_SHORTFALL_MM = 0.02

# ... and one this far beyond its command as slack when they say it pulls at most this share
# of the force limit
SLACK_RATIO = 0.02


def measured_tensions(model: ForwardModel, chords: np.ndarray, psi: np.ndarray,
                      stiffness: np.ndarray) -> np.ndarray:
    """Tendon tensions that hold the measured chords in equilibrium, (3,) (NaN: not seen).

    At an equilibrium every free chord ``jk`` (strictly between its bounds) of face ``k``
    satisfies ``g_jk + T_k = 0`` (:mod:`origami_ros.model.sensitivity`), ``g`` the energy
    gradient (:func:`~origami_ros.model.sensitivity.chord_gradient`: the spherical-joint term
    plus ``1/2 s_jk d(gamma^2)/db``). So the chords and a stiffness give each face's tension:
    the mean of ``-g_jk`` over its free chords. A stalled tendon pulls with the force limit, a
    taut one below it, a slack one with none.

    Args:
        model: the forward model (kernels and parameters).
        chords: (N, 3) measured chords, mm.
        psi: (N, 3) FK angles near the measured shape (an equilibrium's), start of the FK.
        stiffness: (3N,) the stiffness to assume (the nominal design).

    Returns:
        (3,) tension per tendon, model units per mm; NaN for a face without a free chord or
        where the FK fails.
    """
    p = model.params
    b = np.asarray(chords, dtype=np.float64).reshape(model.n, 3)
    g = chord_gradient(model, b, psi, stiffness)
    if g is None:
        return np.full(3, np.nan)
    tol = 1e-6 * p.b_ini
    free = (b > p.b_min + tol) & (b < p.b_ini - tol)
    cnt = free.sum(axis=0)
    tot = np.where(free, -g, 0.0).sum(axis=0)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def measured_equilibrium(e: Equilibrium, chords: np.ndarray, command: np.ndarray,
                         b_ini: float, tolerance_mm: float,
                         tension_ratio: np.ndarray | None = None,
                         stall_ratio: float = 0.9) -> Equilibrium:
    """The measured arm as an equilibrium to differentiate at (one arm, unbatched).

    The corrector's Jacobian belongs to the arm that is there, not to the nominal model's
    equilibrium of the same command: under a stiffness error the two differ in shape and, worse,
    in which chords sit on a bound and which tendons stall, and a Jacobian of the wrong active
    set points the wrong way (measured on 6 random arms 10 % off their design: ``J`` at the
    nominal equilibrium off by 7.5-77 %, at the measured chords with the nominal stiffness by
    0.2-0.9 %). The tendon modes are read from the measured chords: face shortening
    ``N b_ini - sum_j b_jk`` short of the command by more than ``tolerance_mm`` = stalled (the
    achieved displacement is then the shortening), beyond it by more = slack, else taut.

    Args:
        e: the nominal equilibrium of the current command (its FK angles start the FK at the
            measured chords; stiffness, the nominal design).
        chords: (N, 3) measured chords, mm.
        command: (3,) current command, mm.
        b_ini: straight chord length, mm.
        tolerance_mm: taut band of the face shortening around the command, mm.
        tension_ratio: (3,) the measured tensions as shares of the force limit
            (:func:`measured_tensions`; NaN: not seen), or None (kinematics alone).
        stall_ratio: inside the band, a tendon short of its command that pulls at least this
            share of the force limit is stalled.

    Returns:
        An :class:`Equilibrium` with the measured chords, modes, shortening and displacement.
    """
    b = np.asarray(chords, dtype=np.float64)
    d = np.asarray(command, dtype=np.float64)
    fs = b.shape[0] * b_ini - b.sum(axis=0)
    stall = fs < d - tolerance_mm
    slack = fs > d + tolerance_mm
    if tension_ratio is not None:
        r = np.asarray(tension_ratio, dtype=np.float64)
        seen = np.isfinite(r)
        # short of the command and pulling at the force limit: stalled; beyond the command
        # and pulling (next to) nothing: slack
        stall |= seen & (fs < d - STALL_SHORTFALL_MM) & (r >= stall_ratio)
        slack |= seen & (fs > d + STALL_SHORTFALL_MM) & (r <= SLACK_RATIO)
    mode = np.where(stall, STALL, np.where(slack, SLACK, TAUT))
    return Equilibrium(**{**e.__dict__, 'chords': b.copy(), 'mode': mode.astype(e.mode.dtype),
                          'face_shortening': fs, 'tendon_displacement': np.minimum(d, fs)})


class Corrector:
    """The terminal precision corrector of ``B`` arms, with its per-arm approach state.

    Args:
        settings: the corrector's settings.
        model: the nominal forward model.
        step_limit_mm: largest change of a command per step, mm.
        d_max_mm: commands stay in ``[0, d_max_mm]``.
    """

    def __init__(self, settings: CorrectorSettings, model: ForwardModel, step_limit_mm: float,
                 d_max_mm: float):
        self.settings = settings
        self.model = model
        self.step_limit_mm = float(step_limit_mm)
        self.d_max_mm = float(d_max_mm)
        self._approach: dict | None = None                 # state per arm

    def _approach_state(self, d_cur: np.ndarray, goal: np.ndarray) -> dict:
        """Per-arm state of the corrector's approach, reset where a new one starts.

        An arm starts afresh (not engaged, full step bound, no best command) when the batch
        size changed, its goal changed, or its current command is not what the guard sent last
        (a new episode, a command changed elsewhere).
        """
        B = d_cur.shape[0]
        st = self._approach
        if st is None or len(st['engaged']) != B:
            st = self._approach = {
                'sent': np.full((B, 3), np.nan), 'goal': np.full((B, 3), np.nan),
                'engaged': np.zeros(B, dtype=bool), 'rho': np.full(B, self.step_limit_mm),
                'best_err': np.full(B, np.inf), 'best_cmd': d_cur.copy(),
                'judge': np.zeros(B, dtype=bool), 'idle': np.zeros(B, dtype=np.int64)}
        fresh = ~(np.all(np.abs(st['sent'] - d_cur) <= 1e-9, axis=1)
                  & np.all(np.abs(st['goal'] - goal) <= 1e-9, axis=1))
        st['engaged'][fresh] = False
        st['rho'][fresh] = self.step_limit_mm
        st['best_err'][fresh] = np.inf
        st['best_cmd'][fresh] = d_cur[fresh]
        st['judge'][fresh] = False
        st['idle'][fresh] = 0
        st['goal'][:] = goal
        return st

    def correct(self, d_cur: np.ndarray, prop: np.ndarray, tip: np.ndarray, goal: np.ndarray,
                eq: object, chords: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Replace the proposals of the arms near their goal by corrector steps.

        Args:
            d_cur: (B, 3) current commands, mm.
            prop: (B, 3) proposed commands, mm.
            tip: (B, 3) measured tips, mm.
            goal: (B, 3) goals, mm.
            eq: the nominal equilibria of ``d_cur`` (batch of B).
            chords: (B, N, 3) measured chords, mm.
            S: (B, 3N) the nominal design.

        Returns:
            ``(commands (B, 3) mm, engaged (B,) bool)``.
        """
        c = self.settings
        b_ini = self.model.params.b_ini
        err = goal - tip
        dist = np.linalg.norm(err, axis=1)
        st = self._approach_state(d_cur, goal)
        # the policy idles (its proposal barely moves the arm) short of the goal: engage too
        idle = np.abs(prop - d_cur).max(axis=1) < c.idle_step_mm
        st['idle'][:] = np.where(idle, st['idle'] + 1, 0)
        near = dist < c.release_factor * c.radius_mm
        on = np.where(st['engaged'], near,
                      (dist < c.radius_mm) | (near & (st['idle'] >= c.idle_steps)))
        st['engaged'][:] = on
        out = prop.copy()
        for i in np.nonzero(on)[0]:
            if c.trust_region:
                if dist[i] < st['best_err'][i]:          # the best measured so far: keep it
                    if st['judge'][i]:
                        st['rho'][i] = min(2.0 * st['rho'][i], self.step_limit_mm)
                    st['best_err'][i] = dist[i]
                    st['best_cmd'][i] = d_cur[i]
                elif st['judge'][i]:                     # the last step did not help: undo
                    tried = np.abs(d_cur[i] - st['best_cmd'][i]).max()   # it, as applied
                    st['rho'][i] = 0.5 * (tried if tried > 0.0 else st['rho'][i])
                    st['judge'][i] = False
                    out[i] = st['best_cmd'][i]
                    continue
                st['judge'][i] = False
                if st['rho'][i] < c.min_step_mm:         # a local minimum: hold the best
                    out[i] = st['best_cmd'][i]
                    continue
            if dist[i] <= c.deadband_mm:
                out[i] = d_cur[i]
                continue
            try:
                e = eq[i]
                if c.jacobian == 'measured':
                    ratio = measured_tensions(self.model, chords[i], e.psi, S[i]) / \
                        self.model.params.force_limit
                    e = measured_equilibrium(e, chords[i], d_cur[i], b_ini,
                                             c.tendon_tolerance_mm, ratio, c.stall_ratio)
                target, gap = self._dls_target(d_cur[i], err[i], e)
            except (ValueError, np.linalg.LinAlgError):   # no Jacobian here: the policy's step
                on[i] = False
                continue
            delta = target - d_cur[i]
            big = np.abs(delta).max()
            if big < 1e-9:      # no tendon moves the tip here (chords on their bounds): the
                on[i] = False   # policy's step, not a hold that would never end
                continue
            bound = st['rho'][i] if c.trust_region and not gap else self.step_limit_mm
            if big > bound:
                delta *= bound / big
            out[i] = np.clip(d_cur[i] + delta, 0.0, self.d_max_mm)
            # a step through a stalled tendon's excess command or a slack tendon's slack moves
            # the tip only once that gap is crossed: not judged (it would look like a failure)
            st['judge'][i] = c.trust_region and not gap
        return out, on

    def _dls_target(self, d_cur: np.ndarray, err: np.ndarray, e: Equilibrium
                    ) -> tuple[np.ndarray, bool]:
        """Commands (3,) mm the damped-least-squares step on ``err`` (3,) mm aims at.

        Also returns whether the step goes through a gap (a released stalled or a pulled slack
        tendon whose command is not where it acts: the tip moves only once that is crossed).

        A stalled tendon (its motor at the force limit, the command beyond what it achieves)
        moves the tip only once released below its achieved displacement: its column is the
        taut tendon's there (one-sided), used only for a release, whose target is counted from
        the achieved displacement; a stalled tendon that would have to pull further keeps its
        command and drops out of the step.
        """
        c = self.settings
        lam2 = c.damping ** 2
        mode = np.asarray(e.mode)
        stalled = mode == STALL
        slack = mode == SLACK
        one_sided = stalled | slack

        def dls(out: np.ndarray) -> np.ndarray:
            # a one-sided tendon that is not left out acts as a taut one (a stalled one
            # released, a slack one pulled taut); one left out keeps its state, so the
            # Jacobian of the others is the one with it stalled / slack
            m = np.where(one_sided & ~out, TAUT, mode)
            J = tip_jacobian(self.model, Equilibrium(**{**e.__dict__, 'mode': m}))[:, -3:]
            J = np.where(out[None, :], 0.0, J)
            return c.gain * J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), err)

        # a stalled tendon cannot pull further, a slack one cannot push, and no tendon goes
        # beyond its range [0, d_max]: solve without the tendons whose step would (an active
        # set; clipping the full step instead leaves the others' share of it, which need not
        # reduce the error and stalled the trust region at a bound)
        at_lo = d_cur <= 1e-9
        at_hi = d_cur >= self.d_max_mm - 1e-9
        out = np.zeros(3, dtype=bool)
        for _ in range(3):
            step = dls(out)
            more = ~out & (((stalled | at_hi) & (step > 0.0)) | ((slack | at_lo) & (step < 0.0)))
            if not more.any():
                break
            out |= more
        # a released stalled tendon counts from its achieved displacement, a slack one that
        # pulls from where it is taut again (its face's shortening)
        op = np.where(stalled & ~out, np.asarray(e.tendon_displacement),
                      np.where(slack & ~out, np.asarray(e.face_shortening), d_cur))
        gap = bool(np.any(np.abs(op - d_cur) > STALL_SHORTFALL_MM))
        return np.where(out, d_cur, op + step), gap

    def sent(self, commands: np.ndarray) -> None:
        """The commands the guard sent (B, 3), mm: an approach goes on from exactly these."""
        if self._approach is not None:
            self._approach['sent'][:] = commands
