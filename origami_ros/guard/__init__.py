"""The model-based command guard, without ROS: what is sent of a proposed tendon command.

=================  ==========================================================================
``command_guard``  :class:`CommandGuard` (corrector, then shield, batched over arms) and
                   :func:`guard_for_task`
``corrector``      the terminal precision corrector (damped least squares on the measured tip
                   error, trust region) and the measured arm it differentiates at
``shield``         the safety shield (predicted clearance of each candidate command, an
                   ensemble of predictors tracked along the commands sent)
``settings``       their settings (``config/safety_shield.yaml``) and the guard's decision codes
=================  ==========================================================================

Import from the module that defines a name (this package re-exports nothing).
"""
