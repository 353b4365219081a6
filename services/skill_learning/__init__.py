"""Skill learning: the trajectory store and its recorder (thesis 3.4.1, 3.4.5), task patterns,
demonstrations and the knowledge base (thesis 5.6, 5.7).

``python -m services.skill_learning`` runs the REST API (``api.py`` for data
sets and recording, ``tasks_api.py`` for task patterns,
``demonstrations_api.py`` for demonstrations and the knowledge base), the NATS
requests of the recorder (``handlers.py``) and the recorder itself
(``recorder.py``), which files what the recording stream keeps into the SQL
store (``shared.store``). The database is upgraded to the newest migration
when the service starts, and the built-in task patterns are stored once.
Reproducing a learned skill in a new place (thesis 5.7.4 items 2-4, 5.7.6) is
not here yet.
"""
