"""Calibration engine: the maths of the paper, one module per step, pure functions.

Only numpy, scipy and OpenCV are imported here; no I/O, no web, no database.
Frames follow ``docs/conventions.md``: ``T_a_b`` maps frame ``b`` into frame ``a``
(``p_a = T_a_b @ p_b``), lengths in millimetres.
"""
