"""Pure logic of skill learning (thesis 5.5-5.7): no I/O, no event loop.

* :mod:`.tasks`: the task pattern of the scaffolding (thesis 5.5, 5.6, eq.
  5.1-5.8): an initial condition, one track of tasklets per manipulator, the
  events that end the tasklets and the relations between tracks, with
  :func:`~.tasks.validate_task` listing every problem of a task with its path.
* :mod:`.builtin_tasks`: the knot-tying task of thesis 5.6 (fig. 5.5, 5.21).
"""
