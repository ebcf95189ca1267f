"""The simulated arm, without ROS: what ``sim_node`` runs.

``simulator``  :class:`~origami_ros.sim.simulator.Simulator`: the forward model, the thermal state
               of the joints, collision and reset, stepped by ``sim_node``
``thermal``    the thermoplastic stiffness curve (stiffness <-> temperature) and the heater lag
"""
