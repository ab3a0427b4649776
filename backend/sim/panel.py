"""The simulated rear underbody panel: parts off one process, clamped in the fixture.

Section 4.1's part, about 1500 x 1200 mm, with the station YAML's 58 feature points. The
work frame is the part's own, fixed by the 3-2-1 rule on its RPS points (section 2.2):
A (slot) fixes y and z, B (hole) x, y and z, C (plane) z. So on every part, A's y and z,
B's x, y, z and C's z *are* their nominals, and the other coordinates vary:

- the process mean: each point's average part sits off nominal (drawn once per cell, well
  inside the +-2 mm tolerance);
- part-to-part variation of a few tenths of a millimetre per point and axis;
- in the fixture (:func:`clamp`), the part seats with a small rigid shift and the clamps bend
  it elastically a little at the points away from the locators; it also sits at the shop's
  temperature, while the CMM measures it free at 20 C (:mod:`backend.sim.cmm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.engine.frames import FloatArray, rotation_from_rotvec, transform_from_rt
from backend.station.config import StationConfig

STEEL_EXPANSION_PER_K = 11.5e-6

#: Coordinates (x, y, z) each RPS role leaves free on the part: the rest define the frame.
FREE_AXES = {"A": (True, False, False), "B": (False, False, False), "C": (True, True, False)}


@dataclass(frozen=True)
class PanelVariation:
    """How parts vary (mm, deg, K), for :class:`PanelProcess`."""

    process_mean_sigma_mm: float = 0.5
    part_sigma_mm: float = 0.25
    seat_shift_sigma_mm: float = 0.2
    seat_rotation_sigma_deg: float = 0.01
    clamp_deformation_sigma_mm: float = 0.13
    #: Each point's and axis's part-to-part sigma is part_sigma_mm times U(1 - s, 1 + s).
    part_sigma_spread: float = 0.6


@dataclass(frozen=True)
class Part:
    """One physical part: its feature points in its own work frame, free, at 20 C.

    Attributes
    ----------
    serial : str
    points_work_mm : ndarray, shape (P, 3)
        In the station's point order.
    """

    serial: str
    points_work_mm: FloatArray


@dataclass(frozen=True)
class ClampedPart:
    """A part held in the fixture: where its feature points really are in the base frame.

    Attributes
    ----------
    part : Part
    T_base_work : ndarray, shape (4, 4)
        Where the fixture seated this part's work frame.
    points_base_mm : ndarray, shape (P, 3)
        True feature point positions, clamped, at the shop temperature.
    """

    part: Part
    T_base_work: FloatArray
    points_base_mm: FloatArray


class PanelProcess:
    """The line's output: parts scattered about a process mean, per cell seed.

    Parameters
    ----------
    station : StationConfig
    rng : numpy.random.Generator
        Draws the process mean (once).
    variation : PanelVariation
    """

    def __init__(
        self, station: StationConfig, rng: np.random.Generator, variation: PanelVariation
    ) -> None:
        self.names = [p.name for p in station.points]
        self.nominal_work_mm = np.array([p.nominal_work_mm for p in station.points], dtype=float)
        self.free = np.array(
            [FREE_AXES[p.rps] if p.rps else (True, True, True) for p in station.points],
            dtype=bool,
        )
        self.locator = np.array([p.rps is not None for p in station.points], dtype=bool)
        self.variation = variation
        self.process_mean_mm = (
            rng.normal(0.0, variation.process_mean_sigma_mm, self.nominal_work_mm.shape) * self.free
        )
        spread = variation.part_sigma_spread
        self.part_sigma_mm = variation.part_sigma_mm * rng.uniform(
            1.0 - spread, 1.0 + spread, self.nominal_work_mm.shape
        )

    def make_part(self, serial: str, rng: np.random.Generator) -> Part:
        """A new part off the line."""
        deviation = self.process_mean_mm + self.part_sigma_mm * rng.standard_normal(
            self.nominal_work_mm.shape
        )
        return Part(serial, self.nominal_work_mm + deviation * self.free)

    def clamp(
        self,
        part: Part,
        T_base_work_fixture: FloatArray,
        shop_delta_k: float,
        rng: np.random.Generator,
    ) -> ClampedPart:
        """Seat and clamp ``part`` in the fixture at a shop ``shop_delta_k`` above 20 C."""
        v = self.variation
        seat = transform_from_rt(
            rotation_from_rotvec(np.radians(rng.normal(0.0, v.seat_rotation_sigma_deg, 3))),
            rng.normal(0.0, v.seat_shift_sigma_mm, 3),
        )
        T_base_work = T_base_work_fixture @ seat
        deformation = rng.normal(0.0, v.clamp_deformation_sigma_mm, part.points_work_mm.shape)
        deformation[self.locator] = 0.0
        warm = part.points_work_mm * (1.0 + STEEL_EXPANSION_PER_K * shop_delta_k)
        p_work = warm + deformation
        points_base = p_work @ T_base_work[:3, :3].T + T_base_work[:3, 3]
        return ClampedPart(part, T_base_work, points_base)
