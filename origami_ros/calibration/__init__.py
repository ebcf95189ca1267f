"""One arm's file (the fixed schema of docs/spec/calibration.md), excitation plans and fitting.

ROS-free. :mod:`origami_ros.calibration.arm_file` reads and writes the arm file and turns it
into the model, thermal and sensor objects that everything which simulates, plans, guards or
trains uses.
"""
