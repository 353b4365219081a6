"""Robot gateway: the hardware abstraction service (CRTK API, motion safety; thesis 3.1, 3.2, 3.5).

It loads the cell configuration and drives every manipulator through its
adapter (:mod:`.adapters`): one control task per arm sends the newest
setpoint every 3 ms and reads the feedback (:mod:`.arm`), each setpoint
checked before it leaves (finite, joint limits, per-cycle velocity and
acceleration, :mod:`.core.checks`; the whole-cell collision check of thesis
3.2). Arms have the CRTK operating states (:mod:`.core.states`) and commands
(enable, disable, pause, resume, home, reset, hold, servo_jp, move_jp,
servo_cp, move_cp, jaw); :mod:`.instrument` drives an instrument's wheels and
turns its gauge readings into forces (measured_cp, measured_cf, tare);
:mod:`.online` starts and stops online control and its recording;
:mod:`.gateway` holds the cell together (foot switches, emergency stop,
publishing on NATS), :mod:`.api` is the REST and websocket API and
:mod:`.main` the app and its lifespan.

Not here: the teleoperation mapping from the masters and snap mode (thesis
3.4.1, 3.4.2), which need the haptics service.
"""
