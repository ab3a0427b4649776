"""What every robot scan the station takes in must satisfy, wherever it comes from (a robot
calibration session or a drift check): the sphere is one of the station's, and the
controller's joints are within the robot's limits. Each refusal names its field."""

from __future__ import annotations

import numpy as np

from backend.engine.frames import FloatArray
from backend.services.errors import InvalidError
from backend.station.config import SphereConfig, StationConfig


def scanned_sphere(config: StationConfig, name: object, field: str) -> SphereConfig:
    """The station's sphere called ``name``, or a refusal naming ``field``."""
    spheres = {s.name: s for s in config.spheres}
    if name not in spheres:
        raise InvalidError(
            f"no sphere {name!r} in station {config.name!r}; it has {sorted(spheres)}", field
        )
    return spheres[str(name)]


def check_joint_limits(config: StationConfig, joints_deg: FloatArray, field: str) -> None:
    """Refuse joints outside the robot's limits, naming the first one (``field[i]``)."""
    limits = np.array([j.limits_deg for j in config.robot.joints], dtype=float)
    outside = np.flatnonzero((joints_deg < limits[:, 0]) | (joints_deg > limits[:, 1]))
    if len(outside):
        i = int(outside[0])
        raise InvalidError(
            f"joint {i + 1} at {joints_deg[i]:.3f} deg is outside the robot's limits "
            f"{limits[i].tolist()}",
            f"{field}[{i}]",
        )
