"""A controller's arm file at the ROS boundary, the stiffness gate on it, the hardware offsets.

``calibration.control.ControllerArm`` checked against the arm file's own physics
(``ArmFile.stiffness``: curve * scale; ``ArmFile.pulled_mm``: what the motors pull), the
semantics ``sim_node`` and the emulated arm run.
"""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.calibration.control import ControllerArm, controller_model
from origami_ros.control.stiffness_gate import StiffnessGate
from origami_ros.design.search import GoalSearch
from origami_ros.envs.tasks import load_task
from origami_ros.hardware.estimator import StateEstimator
from origami_ros.sim.thermal import ThermalParams, temperature_for_stiffness

ARM = ArmFile(name='shifted', model={'kappa': 0.62, 'force_limit': 0.13},
              thermal={'t_glass': 66.0, 's_rigid': 2.3, 's_soft': 0.45},
              stiffness_scale=tuple(np.linspace(0.85, 1.15, 15)),
              tendon_offset_mm=(1.5, -1.0, 0.5))
NV = 15


def test_setpoints_give_the_design_on_the_files_curve_and_the_nominal_ones_do_not():
    ca = ControllerArm(ARM)
    design = np.linspace(0.8, 1.8, NV)
    sp = ca.setpoints(design)
    assert np.allclose(ARM.stiffness(sp), design, atol=1e-6)
    nominal = temperature_for_stiffness(design, ThermalParams.from_config())
    assert np.abs(ARM.stiffness(nominal) - design).max() > 0.1
    assert ca.model().params.kappa == pytest.approx(0.62)
    assert ca.model().params.force_limit == pytest.approx(0.13)


def test_a_design_a_joint_cannot_reach_is_clamped_to_its_plateau():
    ca = ControllerArm(ARM)
    sp = ca.setpoints(np.full(NV, 2.5))       # above s_rigid * scale for most joints
    th = ARM.thermal_params()
    assert np.all(sp >= th.setpoint_min) and np.all(sp <= th.setpoint_max)
    reach = ca.reachable(np.full(NV, 2.5))
    assert np.allclose(reach, np.minimum(2.3 * np.asarray(ARM.stiffness_scale), 2.5), atol=1e-6)


def test_gate_on_the_arm_file_is_ready_at_its_setpoints_not_at_the_nominal_ones():
    ca = ControllerArm(ARM)
    design = np.full(NV, 1.2)
    g = StiffnessGate(NV, ThermalParams.from_config(), settle_time=0.5, arm=ca)
    g.set_tendons(np.zeros(3), np.zeros(3), 0.0)
    g.set_target(design, 0.0)
    assert np.allclose(ARM.stiffness(g.setpoints), design, atol=1e-6)
    assert g.tick(0.0).publish_setpoints
    nominal_sp = temperature_for_stiffness(design, ThermalParams.from_config())
    for t in np.arange(0.0, 1.0, 0.1):          # the joints at the nominal curve's temperatures
        g.set_tendons(np.zeros(3), np.zeros(3), t)
        g.set_temperatures(nominal_sp, t)
        assert not g.tick(t).ready
    for t in np.arange(1.0, 2.0, 0.1):          # then at the file's setpoints
        g.set_tendons(np.zeros(3), np.zeros(3), t)
        g.set_temperatures(g.setpoints, t)
        st = g.tick(t)
    assert st.ready


def test_commands_cross_to_the_motors_so_that_the_file_arm_pulls_the_design():
    ca = ControllerArm(ARM)
    for D in ([20.0, 20.0, 20.0], [3.0, 0.5, 40.0], [100.0, 2.0, 0.7]):
        c = ca.to_arm_mm(D)
        assert np.all(c >= 0.0)
        assert np.allclose(ARM.pulled_mm(c), D, atol=1e-12)        # the arm's physics
        assert np.allclose(ca.from_arm_mm(c), D)                     # reported back: ours
    # a design below a positive offset is clipped at the motor: reported back it is still ours
    c0 = ca.to_arm_mm([0.0, 0.0, 0.0])
    assert c0[0] == 0.0 and np.allclose(ca.from_arm_mm(c0), 0.0)
    # a command that is not ours (a reset of the arm to 0 while we held 20 mm) is not mistaken
    ca.to_arm_mm([20.0, 20.0, 20.0])
    ca.to_arm_mm([21.0, 21.0, 21.0])
    back = ca.from_arm_mm([0.0, 0.0, 0.0])
    assert np.allclose(back, np.clip(np.zeros(3) + ARM.tendon_offset_mm, 0.0, None))
    assert np.abs(back - 21.0).min() > 15.0


def test_hardware_estimator_applies_the_offset_as_the_arm_does():
    est = StateEstimator(ARM)
    for pull in ([10.0, 10.0, 10.0], [0.5, 3.0, 60.0]):
        assert np.allclose(est.model_displacement(pull), ARM.pulled_mm(pull))
    # a slack tendon (pull <= 0) is not pulled, whatever the offset
    assert np.allclose(est.model_displacement([0.0, -1.0, 0.0]), 0.0)


def test_a_tendon_the_files_offset_pulls_at_zero_counts_as_released():
    # ARM's offsets (1.5, -1.0, 0.5) mm: at a zero command tendons 1 and 3 are pulled, and on
    # rigid joints they stall at the force limit (what sim_node reports for that arm)
    g = StiffnessGate(NV, ThermalParams.from_config(), arm=ControllerArm(ARM))
    g.set_tendons(np.array([-1.5e-3, 0.0, -0.5e-3]), np.array([0.13, 0.0, 0.13]), 0.0)
    assert g.tendon_load(0.0)[0] is False
    g.set_tendons(np.array([-1.5e-3, 0.0, -0.5e-3]), np.array([0.13, 0.05, 0.13]), 0.0)
    assert g.tendon_load(0.0)[0] is True           # tendon 2 is not pulled by an offset
    g.set_tendons(np.array([4e-3, 0.0, 0.0]), np.zeros(3), 0.0)
    assert g.tendon_load(0.0)[0] is True           # a commanded pull is a pull
    g.set_tendons(np.array([0.0, 1.0e-3, 0.0]), np.zeros(3), 0.0)
    assert g.tendon_load(0.0)[0] is False          # offset -1 mm: slack up to 1 mm of pull
    g.set_tendons(np.array([0.0, 1.8e-3, 0.0]), np.zeros(3), 0.0)
    assert g.tendon_load(0.0)[0] is True
    nominal = StiffnessGate(NV, ThermalParams.from_config())
    nominal.set_tendons(np.array([-1.5e-3, 0.0, -0.5e-3]), np.array([0.13, 0.0, 0.13]), 0.0)
    assert nominal.tendon_load(0.0)[0] is True


def test_the_planner_searches_only_designs_the_files_joints_can_reach():
    fm = controller_model(ARM)
    gs = GoalSearch(np.zeros(3), load_task('two_obstacles'), fm, 0.0)
    scale = np.asarray(ARM.stiffness_scale)
    assert np.allclose(gs.lo[:NV], np.clip(0.45 * scale, 0.4, 2.5))
    assert np.allclose(gs.hi[:NV], np.clip(2.3 * scale, 0.4, 2.5))
    nominal = GoalSearch(np.zeros(3), load_task('two_obstacles'),
                         controller_model(ArmFile()), 0.0)
    assert np.allclose(nominal.lo[:NV], 0.4) and np.allclose(nominal.hi[:NV], 2.5)
