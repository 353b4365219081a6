"""Planner: key-frame trajectories, their checks before anything moves, and their execution (thesis 3.4.4, 3.4.5).

``python -m services.planner`` runs the REST API (``api.py``): stored trajectories (every arm's key-frames on a
common clock, ``repository.py`` on the store's ``keyframe_trajectories``), plans with their preview and
violations (``core/``: the sigmoid and TCB interpolation, orientations on SO(3), the samples at the gateway's
period, the gateway's own checks of every sample), and runs (``executor.py``: the gateway plays a checked plan at
its 3 ms cycle; pause, resume, abort; tracking error; a recording as a data set; replay of a recorded data set).
The store's schema is migrated by the skill-learning service; the planner waits for it.
"""
