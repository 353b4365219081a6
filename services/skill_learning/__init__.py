"""Skill learning: the trajectory store, task patterns, demonstrations, knowledge base.

Not implemented yet; see ARCHITECTURE.md for its role.
"""
