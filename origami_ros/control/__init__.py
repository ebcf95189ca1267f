"""The controllers' logic, without ROS: the nodes feed it inputs and publish what it decides.

=========================  ===================================================================
``joint_state``            JointState contents -> model quantities (fold angles, chords,
                           applied command, tendon displacements and tensions)
``resync``                 the re-synchronisation and release rule every command sender follows
                           (clamps, release steps, the timer of an unapplied command)
``input_tracker``          latest value, receive time and update count of each input
``policy_controller``      :class:`PolicyController`: the policy on the arm (``policy_node``)
``goal_flow``              :class:`GoalFlow`: the any-goal reconfiguration (plan, release, heat,
                           drive; ``policy_node``)
``goal_session``           :class:`GoalSession`: an any-goal node's goals through the flow, the
                           planner thread and the driving episodes (``policy_node``)
``scene_change``           whether a new scene is accepted (the arm already clear of its boxes)
``stiffness_gate``         :class:`StiffnessGate`: the stiffness scheduler's rules
                           (``stiffness_scheduler``)
``design_file``            a checkpoint's ``design.json`` (read, check against the arm, open the
                           checkpoint ``policy_node`` runs)
=========================  ===================================================================

Import from the module that defines a name (this package re-exports nothing).
"""
