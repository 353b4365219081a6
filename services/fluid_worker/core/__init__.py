"""Pure numeric core of the fluid worker (thesis 5.7.4, 5.8): no fastapi, nats or sqlalchemy imports.

* :mod:`services.fluid_worker.core.nast2d`: the NaSt2D Navier-Stokes solver and its lid-driven cavity check.
* :mod:`services.fluid_worker.core.generalize`: generalization of 2-D primitives by stirring a fluid.
* :mod:`services.fluid_worker.core._numba`: compiled loops behind an import fallback.

The names are not re-exported here: ``generalize`` is both a module and its main function.
"""
