"""REST API of the station (FastAPI): one router per resource under ``/api/v1``."""
