"""Frontend: serves the browser UI (``web/``) and the system-wide endpoints.

It is the one origin the browser talks to (docs/architecture.md, "Data flow"): the static UI,
``/api/health`` (which services are alive, from their NATS heartbeats),
``/api/cell`` (the validated cell configuration) and ``/ws/health``.
"""
