"""ROS 2 nodes of origami_ros (thin glue over the pure logic in origami_ros.*).

``common`` holds what every node shares (parameter table, QoS, input validation, ``run_node``).
"""
