"""Planner: key-frame trajectories, feasibility, preview and execution.

Not implemented yet; see ARCHITECTURE.md for its role.
"""
