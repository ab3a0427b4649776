"""CMM offsets (Eq. 24) and compensation (Eq. 25)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.engine.compensation import compensate, offsets_from_products
from backend.engine.errors import InputError
from tests.utils.synthetic import products


def test_offsets_remove_an_exact_bias() -> None:
    hybrid, cmm, bias = products(0, 10, 58, bias_mm=3.0, part_sigma_mm=0.5, noise_mm=0.0)
    offsets = offsets_from_products(hybrid, cmm)
    assert offsets.shape == (58, 3)
    assert np.allclose(offsets, -bias, atol=1e-9)
    assert np.allclose(compensate(hybrid, offsets), cmm, atol=1e-9)


def test_offsets_from_noisy_products_stay_within_bounds() -> None:
    # 15 products, 0.08 mm hybrid noise: the offset's error is 0.08 / sqrt(15) = 0.02 mm.
    hybrid, cmm, bias = products(1, 15, 58, bias_mm=3.0, part_sigma_mm=0.5, noise_mm=0.08)
    error = offsets_from_products(hybrid, cmm) + bias
    assert np.sqrt(np.mean(error**2)) < 0.03
    later, later_cmm, _ = products(1, 15, 58, bias_mm=3.0, part_sigma_mm=0.5, noise_mm=0.08)
    residual = compensate(later, offsets_from_products(hybrid, cmm)) - later_cmm
    assert np.abs(residual.mean()) < 0.01


def test_eq24_is_cmm_minus_hybrid() -> None:
    hybrid = np.zeros((2, 1, 3))
    cmm = np.array([[[1.0, 2.0, 3.0]], [[3.0, 2.0, 1.0]]])
    assert np.allclose(offsets_from_products(hybrid, cmm), [[2.0, 2.0, 2.0]])
    assert np.allclose(compensate(np.ones((1, 3)), np.array([[2.0, 2.0, 2.0]])), [[3, 3, 3]])


def test_bad_shapes_name_their_field() -> None:
    hybrid, cmm, _ = products(2, 3, 4, 1.0, 0.1, 0.0)
    with pytest.raises(InputError, match="as hybrid_mm") as info:
        offsets_from_products(hybrid, cmm[:, :3])
    assert info.value.field == "cmm_mm"
    with pytest.raises(InputError, match="products, points, 3") as info:
        offsets_from_products(hybrid[0], cmm)
    assert info.value.field == "hybrid_mm"
    bad = hybrid.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        offsets_from_products(bad, cmm)
    with pytest.raises(InputError, match="one \\[dx, dy, dz\\] per point") as info:
        compensate(hybrid, np.zeros((3, 3)))
    assert info.value.field == "offsets_mm"
