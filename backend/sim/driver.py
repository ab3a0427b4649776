"""The simulated cell behind the :class:`~backend.station.driver.StationDriver` protocol.

The simulator's driver: a :class:`backend.sim.cell.SimulatedCell` drawn from a seed, the one
the command line and the app factory choose by default. The part in the fixture is loaded
with :meth:`SimDriver.load_product` (the simulated PLC).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from backend.engine.errors import InputError
from backend.engine.frames import FloatArray
from backend.sim.cell import SimParams, SimulatedCell
from backend.station.config import StationConfig, load_station


def _pose(value: FloatArray, field: str) -> FloatArray:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError("a pose is a finite 4x4 matrix", field)
    return T


class SimDriver:
    """Drives a simulated cell.

    Parameters
    ----------
    station : StationConfig, optional
        Defaults to the paper's cell.
    seed : int
        The cell's seed (robot errors, mounts, noise).
    params : SimParams, optional
    """

    def __init__(
        self, station: StationConfig | None = None, seed: int = 0, params: SimParams | None = None
    ) -> None:
        self.cell = SimulatedCell(station or load_station(), seed, params)

    @property
    def station(self) -> StationConfig:
        return self.cell.station

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        self.cell.move_flange(_pose(T_base_flange, "T_base_flange"))

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        self.cell.move_joints(np.asarray(joints_deg, dtype=float))

    def read_flange_pose(self) -> FloatArray:
        return self.cell.reported_flange_pose()

    def read_joints(self) -> FloatArray:
        return self.cell.robot.joints_deg

    def capture_profile(self, sensor: str) -> FloatArray:
        return self.cell.capture_profile(sensor)

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        return self.cell.capture_image(sensor)

    def measure_point(self, point: str) -> FloatArray:
        return self.cell.measure_feature(point)

    def load_product(self, serial: str, seed: int, day: float | None = None) -> None:
        """Clamp part ``(serial, seed)`` in the fixture (what the line's PLC does); with no
        ``day``, at the shop time of :meth:`set_day`."""
        self.cell.load_product(serial, seed, day)

    def set_day(self, day: float) -> float:
        """Set the shop time (the robot and sensors warm for that day); the shop's
        temperature above the calibration's, K (:meth:`SimulatedCell.set_day`)."""
        return self.cell.set_day(day)

    @property
    def robot_time_s(self) -> float:
        """Robot time spent so far: PTP moves with settling, and profiles, s."""
        return self.cell.robot_time_s

    def unload_product(self) -> None:
        """Empty the fixture."""
        self.cell.unload_product()

    def certified_sphere_distance_mm(self, first: str, second: str) -> float:
        """The distance of two standard spheres' centres as their certificate gives it, mm."""
        return self.cell.certified_sphere_distance_mm(first, second)
