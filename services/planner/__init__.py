"""Planner: key-frame trajectories, feasibility, preview and execution.

Not implemented yet: the package is empty and no process runs it.
docs/architecture.md ("Services and processes") says what it is meant for.
"""
