"""The simulated arm behind ``sim_node``: model, thermal state, collision, reset. No rclpy.

:class:`Simulator` is everything ``sim_node`` does except talking ROS: the forward model
(:class:`origami_ros.model.ForwardModel`) solved quasi-statically from its last equilibrium, the
VSJ temperatures (:class:`origami_ros.sim.thermal.ThermalState`: first-order lag behind the heater
setpoints, stiffness from the thermoplastic curve), the task's obstacles and goal
(:func:`origami_ros.envs.tasks.load_task`), the collision check
(:mod:`origami_ros.envs.collision`) and the reset. Units are the model's: mm, rad, °C, s.

Decisions:

* A solve that raises or does not converge keeps the last good equilibrium (its
  ``command`` is then the last command the arm really reached: what ``tendon_command_applied``
  reports) and is retried at the next step from it.
* With an arm file (``arm``, :class:`origami_ros.calibration.arm_file.ArmFile`) the simulator
  runs *that* arm: its model overrides (``kappa``, ``force_limit``), its thermal curve, its
  ``stiffness_scale`` (joint k's stiffness is ``curve(T_k) * stiffness_scale[k]``), its tendon
  offsets (the motor pulls ``clip(D + offset, 0, d_max)``; commands and the achieved
  displacements it reports are in the motor's frame, as an encoder reports them) and its
  sensors (:meth:`Simulator.sense`: seeded Gaussian noise on tip, temperatures and tensions).
* When neither the command nor the stiffness changed and the last solve converged, the solve is
  skipped.
* :meth:`Simulator.cold_stall` says when a command stalls every pulled tendon at the force limit
  while the joints are rigid (cold): the tip then does not move, which a user who has not heated
  the joints first would otherwise not understand.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from origami_ros.envs import collision
from origami_ros.envs.scene import start_collision
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel
from origami_ros.model.forward import Equilibrium
from origami_ros.sim import thermal
from origami_ros.units import MM

__all__ = ['Simulator', 'SolveResult', 'quaternion_xyzw', 'thermal_params_for']


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (or a stack of them).

    scipy's ``Rotation.from_matrix(R).as_quat(canonical=True)``, value for value: a matrix that
    is orthonormal to 1e-12 with a positive determinant (every pose of the model) goes through
    scipy's own formulas (the largest of the trace and the diagonal picks the case) in plain
    floats, about 5 us instead of scipy's 0.1-0.2 ms per call on this machine (seven calls a tick
    in ``sim_node`` were a quarter of its CPU time); any other matrix goes to scipy itself.

    Args:
        R: rotation matrix, shape (3, 3), or (n, 3, 3).

    Returns:
        The quaternion, shape (4,) (or (n, 4)), scipy's ``Rotation`` convention (scalar last).
    """
    R = np.asarray(R, dtype=float)
    ms = R.reshape(-1, 3, 3).tolist()
    out = [_quaternion_exact(m) for m in ms]
    if None in out:
        return Rotation.from_matrix(R).as_quat(canonical=True)
    return np.array(out, dtype=float).reshape(R.shape[:-2] + (4,))


def _quaternion_exact(m: list) -> tuple[float, float, float, float] | None:
    """Scipy's quaternion of a nested-list matrix; None unless orthonormal with det > 0."""
    (a, b, c), (d, e, f), (g, h, i) = m
    tol = 1e-12           # scipy orthonormalises (SVD) a matrix off by more; leave it to scipy
    if not (abs(a * a + b * b + c * c - 1.0) <= tol and abs(d * d + e * e + f * f - 1.0) <= tol
            and abs(g * g + h * h + i * i - 1.0) <= tol and abs(a * d + b * e + c * f) <= tol
            and abs(a * g + b * h + c * i) <= tol and abs(d * g + e * h + f * i) <= tol
            and a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) > 0.0):
        return None
    tr = a + e + i
    dec = (a, e, i, tr)
    k = dec.index(max(dec))          # np.argmax: the first of equal maxima
    if k == 0:
        q = (1 - tr + 2 * a, d + b, g + c, h - f)
    elif k == 1:
        q = (d + b, 1 - tr + 2 * e, h + f, c - g)
    elif k == 2:
        q = (g + c, h + f, 1 - tr + 2 * i, d - b)
    else:
        q = (h - f, c - g, d - b, 1 + tr)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    x, y, z, w = (v / n for v in q)
    if w < 0 or (w == 0 and (x < 0 or (x == 0 and (y < 0 or (y == 0 and z < 0))))):
        x, y, z, w = -x, -y, -z, -w       # canonical: w >= 0, then the first non-zero > 0
    return x, y, z, w


def thermal_params_for(arm: object, *, tau: float, ambient: float, setpoint_min: float,
                       setpoint_max: float) -> thermal.ThermalParams:
    """The simulated joints' thermal parameters: an arm file's curve and lag, else the config's.

    Args:
        arm: the arm file (:class:`~origami_ros.calibration.arm_file.ArmFile`) or None; its
            curve and time constant are the arm's physics (``tau`` is then not used).
        tau: the heater lag, s (``config/thermal.yaml`` otherwise).
        ambient: the ambient temperature, degC.
        setpoint_min: the lowest heater setpoint, degC.
        setpoint_max: the highest heater setpoint, degC.
    """
    if arm is not None:
        return thermal.ThermalParams.from_config(
            None, **{**dict(arm.thermal), 'ambient': ambient, 'setpoint_min': setpoint_min,
                     'setpoint_max': setpoint_max})
    return thermal.ThermalParams.from_config(tau=tau, ambient=ambient, setpoint_min=setpoint_min,
                                             setpoint_max=setpoint_max)


@dataclasses.dataclass(frozen=True)
class SolveResult:
    """Outcome of one :meth:`Simulator.step`.

    Attributes:
        solved: a solve ran (False: nothing changed, the last equilibrium still holds).
        ok: the equilibrium was updated (False after an error or a non-converged solve).
        error: what went wrong (empty when ok or not solved).
        seconds: wall time of the solve, s.
    """

    solved: bool
    ok: bool
    error: str = ''
    seconds: float = 0.0


class Simulator:
    """The arm's state: command, temperatures, equilibrium; stepping and reset.

    Args:
        n_modules: number of modules N.
        thermal_params: thermal model (time constant, ambient, safe setpoint range).
        initial_stiffness: optional start stiffness (1 or 3N values): the joints start at, and
            the heaters hold, the temperatures of these stiffnesses; None: all at ambient.
        task: task name of ``config/tasks.yaml`` (obstacles and goal), or empty for none.
        model: a forward model to reuse (default: a new one for ``n_modules``, or the arm's).
        arm: the arm file whose physics and sensors to simulate (None: the nominal arm,
            ``thermal_params`` as given).
        seed: seed of the sensor noise.

    Raises:
        ValueError: bad initial stiffness or unknown task.
    """

    def __init__(self, n_modules: int, thermal_params: thermal.ThermalParams,
                 initial_stiffness: list[float] | None = None, task: str = '',
                 model: ForwardModel | None = None, arm: object = None,
                 seed: int | None = None):
        self.n = int(n_modules)
        self.arm = arm
        if arm is not None and arm.n_modules != self.n:
            raise ValueError(f'arm file {arm.name!r} has {arm.n_modules} modules, the simulator '
                             f'{self.n}')
        self.model = model or (arm.forward_model() if arm is not None
                               else ForwardModel(n_modules=self.n))
        self.scale = (np.asarray(arm.stiffness_scale, dtype=float) if arm is not None
                      else np.ones(3 * self.n))
        self.offset_mm = (np.asarray(arm.tendon_offset_mm, dtype=float) if arm is not None
                          else np.zeros(3))
        self.rng = np.random.default_rng(seed)
        p = self.model.params
        self.d_max_mm = float(p.d_max)
        self.thermal = thermal.ThermalState(3 * self.n, thermal_params,
                                            initial_stiffness=initial_stiffness or None)
        self.command_mm = np.zeros(3)
        self.stiffness = self._stiffness()
        self.eq: Equilibrium = self.model.solve(self._pulled(self.command_mm), self.stiffness)
        self._last_solved = (self.command_mm.copy(), self.stiffness.copy())
        self.goal_mm: np.ndarray | None = None
        self.obstacles = np.zeros((0, 5))
        self.set_task(task)

    # configuration ---------------------------------------------------------------------------
    def set_task(self, name: str) -> None:
        """Use the obstacles and goal of task ``name`` (empty: none).

        Raises:
            ValueError: unknown task.
        """
        if not name:
            self.goal_mm, self.obstacles = None, np.zeros((0, 5))
            return
        t = load_task(name, self.n)
        self.goal_mm = np.asarray(t.goal, dtype=float)
        self.obstacles = collision.obstacle_arrays(t.obstacles)

    def use_scene(self, scene: object, clearance: float) -> str | None:
        """Use the boxes of ``scene`` unless the arm, as it is now, already collides in it.

        Args:
            scene: a :class:`~origami_ros.envs.scene.Scene`.
            clearance: the collision clearance, mm.

        Returns:
            None when the obstacles are now the scene's, else why not (they stay as they were).
        """
        why = start_collision(scene, self.eq.plate_poses, clearance)
        if why:
            return why
        self.obstacles = collision.box_arrays(scene)
        return None

    def set_thermal_params(self, **changes: float) -> None:
        """Change thermal parameters (``tau``, ``ambient``, ``setpoint_min``, ``setpoint_max``).

        The setpoints are re-clamped to the new safe range.
        """
        self.thermal.params = dataclasses.replace(self.thermal.params, **changes)
        pr = self.thermal.params
        self.thermal.setpoint[:] = np.clip(self.thermal.setpoint, pr.setpoint_min,
                                           pr.setpoint_max)

    # inputs ----------------------------------------------------------------------------------
    def command(self, d_mm: np.ndarray) -> bool:
        """Set the tendon command (clamped to ``[0, d_max]`` mm).

        Args:
            d_mm: absolute tendon displacements, shape (3,), mm.

        Returns:
            Whether the command changed.
        """
        new = np.clip(np.asarray(d_mm, dtype=float).reshape(3), 0.0, self.d_max_mm)
        changed = not np.array_equal(new, self.command_mm)
        self.command_mm = new
        return changed

    def jumping_tendons(self, d_mm: np.ndarray, max_step_mm: float) -> list[int]:
        """Tendons (1-based) on which a command differs from the applied one by more than a step.

        The arm's own guard of the re-synchronisation rule (``sim_node``'s ``max_command_step``):
        a command further than ``max_step_mm`` from :attr:`applied_command_mm` on any tendon is
        a jump (e.g. a command still in flight when the arm was reset) and is not applied.

        Args:
            d_mm: the new command, shape (3,), mm (already within ``[0, d_max]``).
            max_step_mm: the largest change allowed, mm; 0 or less: no limit.

        Returns:
            The tendons that would jump, empty when the command may be applied.
        """
        if max_step_mm <= 0:
            return []
        diff = np.abs(np.asarray(d_mm, dtype=float).reshape(3) - self.applied_command_mm)
        return [k + 1 for k in range(3) if diff[k] > max_step_mm + 1e-6]   # + float round trip

    def set_setpoints(self, T_set: np.ndarray) -> np.ndarray:
        """Set heater setpoints (°C, 3N), clamped to the safe range; returns the clamped mask."""
        return self.thermal.set_setpoints(T_set)

    def reset(self) -> None:
        """Tendons released, straight arm, temperatures and setpoints at ambient."""
        self.command_mm = np.zeros(3)
        self.thermal.reset()
        self.stiffness = self._stiffness()
        self.eq = self.model.solve(self._pulled(self.command_mm), self.stiffness)
        self._last_solved = (self.command_mm.copy(), self.stiffness.copy())

    # stepping --------------------------------------------------------------------------------
    def _stiffness(self) -> np.ndarray:
        p = self.model.params
        return np.clip(self.thermal.stiffness * self.scale, p.s_min, p.s_max)

    def _pulled(self, d_mm: np.ndarray) -> np.ndarray:
        """What the motors pull for a command (motor frame): ``clip(D + offset, 0, d_max)``."""
        return np.clip(np.asarray(d_mm, dtype=float) + self.offset_mm, 0.0, self.d_max_mm)

    def step(self, dt: float) -> SolveResult:
        """Advance the temperatures by ``dt`` s and solve for the current command.

        Args:
            dt: time since the last step, s (>= 0).

        Returns:
            What the solve did (see :class:`SolveResult`).
        """
        if dt > 0:
            T = thermal.heater_step(self.thermal.temperature, self.thermal.setpoint, dt,
                                    self.thermal.params.tau)
            if np.isfinite(T).all():
                self.thermal.temperature[:] = T
        self.stiffness = self._stiffness()
        D, S = self.command_mm, self.stiffness
        lastD, lastS = self._last_solved
        if np.array_equal(D, lastD) and np.array_equal(S, lastS) and bool(self.eq.converged):
            return SolveResult(solved=False, ok=True)
        t0 = time.perf_counter()
        try:
            eq = self.model.solve(self._pulled(D), S, start=self.eq)
        except (ValueError, FloatingPointError, ArithmeticError) as e:
            return SolveResult(True, False, f'forward model refused the state ({e})',
                               time.perf_counter() - t0)
        dt_solve = time.perf_counter() - t0
        fields = (eq.tip_position, eq.tip_rotation, eq.plate_poses, eq.vsj_angles,
                  eq.tendon_displacement, eq.tendon_tension)
        if not (bool(eq.converged) and all(np.isfinite(np.asarray(f)).all() for f in fields)):
            return SolveResult(True, False, f'forward model did not converge for D = '
                                            f'{np.round(D, 3).tolist()} mm after '
                                            f'{int(eq.iterations)} iterations', dt_solve)
        self.eq = eq
        self._last_solved = (D.copy(), S.copy())
        return SolveResult(True, True, '', dt_solve)

    def sense(self) -> dict[str, np.ndarray]:
        """What the arm's sensors read now: the truth plus the arm file's noise (seeded).

        Returns:
            ``tip_mm`` (3,), ``temperature_c`` (3N,), ``tension`` (3,) and ``displacement_mm``
            (3,): what the motors achieved in their own frame (``min(D, achieved - offset)``;
            exact, as an encoder). Without an arm file, or with exact sensors, the truth.
        """
        return self.sense_rest(self.sense_tip())

    def sense_tip(self) -> np.ndarray:
        """The tracker's reading of the tip now, mm (3,): the first half of :meth:`sense`.

        ``sense_rest(sense_tip())`` is :meth:`sense` (the same noise draws, in the same order),
        so a node can publish the tip before it reads the other sensors.
        """
        tip = np.asarray(self.eq.tip_position, dtype=float).copy()
        sn = self.arm.sensors if self.arm is not None else None
        if sn is not None and not sn.exact and sn.tip_noise_mm:
            tip = tip + self.rng.normal(0.0, sn.tip_noise_mm, 3)
        return tip

    def sense_rest(self, tip_mm: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`sense` given the tip's reading ``tip_mm`` from :meth:`sense_tip`."""
        eq = self.eq
        temp = self.thermal.temperature.copy()
        tension = np.asarray(eq.tendon_tension, dtype=float).copy()
        disp = np.minimum(self.applied_command_mm,
                          np.asarray(eq.tendon_displacement, dtype=float) - self.offset_mm)
        sn = self.arm.sensors if self.arm is not None else None
        if sn is not None and not sn.exact:
            r = self.rng
            if sn.temperature_noise_c:
                temp = temp + r.normal(0.0, sn.temperature_noise_c, temp.shape)
            if sn.tension_noise_rel:
                tension = tension * (1.0 + r.normal(0.0, sn.tension_noise_rel, 3))
        return {'tip_mm': tip_mm, 'temperature_c': temp, 'tension': tension,
                'displacement_mm': disp}

    # outputs ---------------------------------------------------------------------------------
    @property
    def applied_command_mm(self) -> np.ndarray:
        """The command the current equilibrium was solved for, mm, (3,).

        What the arm has reached; it lags :attr:`command_mm` only while a solve fails.
        """
        return self._last_solved[0].copy() if np.any(self.offset_mm) else \
            np.asarray(self.eq.command, dtype=float).copy()

    def collides(self, clearance: float) -> bool:
        """Whether the arm is closer than ``clearance`` (mm) to an obstacle of the task."""
        if self.obstacles.shape[0] == 0:
            return False
        return bool(collision.in_collision(self.eq.plate_poses, self.obstacles, clearance))

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """End points of the arm's segments (links and chords, then plate outlines), mm.

        Returns:
            ``(p0, p1)``, each of shape (M, 3), ``M = 6 N + 3 (N + 1)``.
        """
        return collision.arm_segments(self.eq.plate_poses)

    def cold_stall_warning(self) -> str:
        """What to tell the user while :meth:`cold_stall` holds (units of the topics: m, degC)."""
        return (f'tendon command {np.round(self.command_mm * MM, 4).tolist()} m stalls at the '
                f'force limit: every joint is rigid at '
                f'{float(np.min(self.thermal.temperature)):.0f} degC, so the tip does not move. '
                f'Heat the joints first (vsj_heater_setpoints, or a stiffness_scheduler target)')

    def cold_stall(self, rigid_margin: float = 1e-6) -> bool:
        """Whether the current command stalls at the force limit on rigid joints.

        True when the command pulls at least one tendon, every pulled tendon reached less than
        its command (the motor stalled at the force limit), and every joint is at the rigid
        plateau (cold: not heated).

        Args:
            rigid_margin: how close to ``s_rigid`` a joint counts as rigid.
        """
        pulled = self.command_mm > 1e-9
        if not pulled.any():
            return False
        short = np.asarray(self.eq.tendon_displacement) < self._pulled(self.command_mm) - 1e-6
        rigid = np.all(self.stiffness >= self.thermal.params.s_rigid * self.scale - rigid_margin)
        return bool(rigid and np.all(short[pulled]))
