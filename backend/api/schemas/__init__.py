"""API schemas, apart from the ORM models: ``XCreate`` in, ``XPublic`` out."""
