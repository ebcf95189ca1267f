"""Offline evaluation of checkpoints, without ROS.

=====================  =====================================================================
``rollout``            deterministic episodes of a checkpoint on a task, their summary, a plot
``robustness``         success, distance and collisions under model error (seeded arms)
``offline_recording``  an offline episode written as the MCAP topics the nodes record
=====================  =====================================================================
"""
