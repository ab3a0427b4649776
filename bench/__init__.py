"""Benchmarks run by ``make bench``: each ``bench/<name>.py`` has a ``main() -> None``."""
