"""The ``StationDriver`` protocol: everything the station asks of a cell.

Nothing above the driver knows whether it talks to the simulated cell
(:class:`backend.sim.driver.SimDriver`), to captures recorded on a real cell
(:class:`backend.station.file_driver.FileDriver`) or to a robot controller.

Frames and units as in the contract (``docs/conventions.md``): poses ``T_base_flange`` are
4x4 arrays mapping flange coordinates into the robot base frame, millimetres; joint angles
in degrees; sensor readings in that sensor's frame (OpenCV camera axes).

Every method raises :class:`backend.engine.errors.InputError` on a request the cell cannot
carry out (unknown sensor or point: ``field="sensor"``/``"point"``; unreachable pose:
``field="T_base_flange"``; nothing recorded for a step: the field of that request, e.g.
``"joints_deg"`` for joint angles a recording lacks).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from backend.engine.frames import FloatArray
from backend.station.config import StationConfig


@runtime_checkable
class StationDriver(Protocol):
    """A hybrid inspection cell: one robot with the flexible sensor, fixed sensors."""

    @property
    def station(self) -> StationConfig:
        """The configuration of the cell this driver runs."""
        ...

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        """Move the robot so that its flange is at ``T_base_flange`` (4, 4), mm."""
        ...

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        """Move the robot to joint angles ``joints_deg`` (6,), degrees."""
        ...

    def read_flange_pose(self) -> FloatArray:
        """The flange pose ``T_base_flange`` (4, 4) as the robot controller reports it."""
        ...

    def read_joints(self) -> FloatArray:
        """The joint angles ``(6,)``, degrees, as the robot controller reports them (the
        commanded ones: what the robot calibration's forward kinematics is evaluated at)."""
        ...

    def capture_profile(self, sensor: str) -> FloatArray:
        """A laser stripe profile ``(N, 3)`` from ``sensor``, its frame, mm; NaN rows where
        the sensor saw nothing (the contract's ``null`` points)."""
        ...

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        """An 8-bit grey image ``(H, W)`` from ``sensor``'s camera."""
        ...

    def measure_point(self, point: str) -> FloatArray:
        """The feature point ``point`` as its sensor measures it now, ``(3,)`` mm, sensor
        frame (a flexible point from wherever the robot is: move to its taught pose first)."""
        ...


class DriverProxy:
    """A driver that passes every call to ``driver``: the base of drivers that watch
    another one (:class:`backend.station.file_driver.FileRecorder` records the calls),
    each overriding the calls it watches."""

    def __init__(self, driver: StationDriver) -> None:
        self.driver = driver

    @property
    def station(self) -> StationConfig:
        return self.driver.station

    def move_to_pose(self, T_base_flange: FloatArray) -> None:
        self.driver.move_to_pose(T_base_flange)

    def move_to_joints(self, joints_deg: FloatArray) -> None:
        self.driver.move_to_joints(joints_deg)

    def read_flange_pose(self) -> FloatArray:
        return self.driver.read_flange_pose()

    def read_joints(self) -> FloatArray:
        return self.driver.read_joints()

    def capture_profile(self, sensor: str) -> FloatArray:
        return self.driver.capture_profile(sensor)

    def capture_image(self, sensor: str) -> NDArray[np.uint8]:
        return self.driver.capture_image(sensor)

    def measure_point(self, point: str) -> FloatArray:
        return self.driver.measure_point(point)
