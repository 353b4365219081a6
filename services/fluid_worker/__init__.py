"""Fluid worker: Navier-Stokes generalization of 2-D primitives.

Not implemented yet; see ARCHITECTURE.md for its role.
"""
