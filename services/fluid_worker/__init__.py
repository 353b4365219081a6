"""Fluid worker: generalization of 2-D primitives by a Navier-Stokes simulation (thesis 5.7.4, 5.8).

``core/`` holds the solver (:mod:`~services.fluid_worker.core.nast2d`) and the
generalization (:mod:`~services.fluid_worker.core.generalize`); the service
(:mod:`~services.fluid_worker.main`, :mod:`~services.fluid_worker.handlers`)
serves it to the other services over NATS, ``aramis fluid generalize`` from the
command line.
"""
