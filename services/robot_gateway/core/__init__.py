"""Pure logic of the robot gateway (thesis 3, 3.1, 3.5): no I/O, no event loop, NumPy only.

The gateway runs one control thread per manipulator every 3 ms (thesis 3.5).
What that thread decides, and can be tested without a device, lives here:

* The checks themselves live in :mod:`shared.safety` (the planner judges whole
  trajectories with the same objects): :class:`~shared.safety.checks.SetpointGuard`,
  the last check of every joint setpoint before it goes to the hardware, and
  :class:`~shared.safety.port.PortGuard`, the port constraint (thesis 3.3.4).
* :mod:`.states`: :class:`~.states.ArmStateMachine`, the CRTK operating state
  (DISABLED, ENABLED, PAUSED, FAULT) of one arm, with homed and busy flags.
* :mod:`.motion`: :class:`~.motion.JointMove`, the synchronized trapezoidal
  move of ``move_jp``, the tracking of a stream (:class:`~.motion.TrackingFilter`,
  :class:`~.motion.SynchronizedTrackingFilter`), and
  :class:`~.motion.StopProfile`, the controlled stop (category 2) of ``pause``
  and of a fault with power still on.
* :mod:`.path_profile`: :class:`~.path_profile.SplinePath`, a C² joint path
  through waypoints, and :class:`~.path_profile.PathProfile`, its time-optimal
  motion within the joint limits and its stop along the path.
* :mod:`.port_path`: :func:`~.port_path.plan_port_path`, the ``move_cp`` of an
  inserted instrument as a path about its port, planned in chunks.
* :mod:`.trajectory`: :class:`~.trajectory.SampledTrajectory`, a planned trajectory's
  samples at the control period, and :class:`~.trajectory.TrajectoryClock`, the clock
  all arms of a run play them on, which brakes and ramps along the path.
"""
