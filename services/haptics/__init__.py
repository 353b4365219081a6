"""Haptics: PHANToM master devices, pose acquisition and force rendering.

Not implemented yet; see ARCHITECTURE.md for its role.
"""
