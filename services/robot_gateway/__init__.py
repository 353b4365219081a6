"""Robot gateway: the hardware abstraction service (CRTK API, motion safety).

Not implemented yet; see ARCHITECTURE.md for its role.
"""
