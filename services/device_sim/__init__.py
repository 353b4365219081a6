"""The simulated cell: device simulators that speak the real wire protocols.

Not implemented yet; see ARCHITECTURE.md for its role.
"""
