"""Per-point CMM offsets and their compensation (the paper's Eq. 24-25).

After installation a few products are measured by the hybrid system and by a CMM; the
systematic error of each feature point is the mean over those n products of CMM minus
hybrid (Eq. 24, ERRATA: the offset is ``(dx, dy, dz)``), and later measurements are
compensated by adding it (Eq. 25).
"""

from __future__ import annotations

import numpy as np

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray


def check_products(values: object, field: str, shape: tuple[int, ...] | None = None) -> FloatArray:
    """A finite (n, P, 3) array of per-product point coordinates, or an :class:`InputError`."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(
            "expected numbers: [[[x, y, z], ...per point], ...per product]", field
        ) from exc
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"expected shape (products, points, 3), got {arr.shape}", field)
    if shape is not None and arr.shape != shape:
        raise InputError(f"expected shape {shape} (as hybrid_mm), got {arr.shape}", field)
    if not np.all(np.isfinite(arr)):
        raise InputError("NaN or infinite coordinate", field)
    return arr


def offsets_from_products(hybrid_mm: FloatArray, cmm_mm: FloatArray) -> FloatArray:
    """Eq. 24: per-point offsets ``mean_i (CMM_i - hybrid_i)``, (P, 3) mm.

    Parameters
    ----------
    hybrid_mm, cmm_mm : ndarray, shape (n, P, 3)
        The same n products' P points by the hybrid system (uncompensated) and the CMM,
        work frame, mm.
    """
    hybrid = check_products(hybrid_mm, "hybrid_mm")
    cmm = check_products(cmm_mm, "cmm_mm", hybrid.shape)
    return np.asarray(np.mean(cmm - hybrid, axis=0), dtype=float)


def compensate(measured_mm: FloatArray, offsets_mm: FloatArray) -> FloatArray:
    """Eq. 25: ``measured + offset`` per point; ``measured`` (..., P, 3), offsets (P, 3)."""
    measured = np.asarray(measured_mm, dtype=float)
    offsets = np.asarray(offsets_mm, dtype=float)
    if measured.ndim < 2 or offsets.shape != measured.shape[-2:]:
        raise InputError(
            f"need one [dx, dy, dz] per point {measured.shape[-2:]}, got {offsets.shape}",
            "offsets_mm",
        )
    if not np.all(np.isfinite(offsets)):
        raise InputError("NaN or infinite offset", "offsets_mm")
    return measured + offsets
