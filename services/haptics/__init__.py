"""Haptics: PHANToM master devices, pose acquisition and force rendering.

Not implemented yet: the package is empty and no process runs it.
docs/architecture.md ("Services and processes") says what it is meant for.
"""
