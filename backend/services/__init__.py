"""Use cases of the station (DESIGN.md, services layer): they import the engine and the store.

Each public function takes an open :class:`sqlalchemy.orm.Session` and leaves committing
to its caller, so one request is one transaction. Failures are :class:`ServiceError`\\ s
(see :mod:`backend.services.errors`) or the engine's ``InputError``.
"""
