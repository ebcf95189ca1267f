"""origami_ros: tendon-driven origami manipulator with variable-stiffness joints."""
__version__ = '0.1.0'
