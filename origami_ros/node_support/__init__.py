"""What the nodes share that needs no ROS: it is unit-tested, and used by tools, without rclpy.

====================  ========================================================================
``parameter_schema``  the nodes' parameters declared once in ``config/params/<node>.yaml``
                      (generate_parameter_library's schema): reading, validating, typed objects
``validation``        validation of array inputs (``Float64MultiArray`` data), NaN guards
``throttled_log``     rate-limited warnings keyed by what went wrong, for any logger
``process``           start-up errors and signal handlers that only set a flag
====================  ========================================================================

The rclpy side (declaring the parameters, QoS, ``run_node``) is :mod:`origami_ros.nodes.common`.
"""
