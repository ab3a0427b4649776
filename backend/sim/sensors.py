"""The simulated laser-line sensors: camera, laser plane, true mounting, feature readings.

A laser-line sensor (paper section 2.1) is a camera (``K``, OpenCV ``dist``) and a laser
plane fixed in its frame; it reports 3D points in its own frame (OpenCV axes, +z forward).
The flexible sensor's true hand-eye ``T_flange_sensor`` is the paper's calibrated matrix of
section 4.2, projected onto SO(3) (ERRATA: the printed matrix is rounded and not exactly
orthonormal). A stationary sensor's true ``T_base_sensor`` is its design pose plus a mounting
error drawn per seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.engine.frames import FloatArray, orthonormalize, transform_from_rt

#: Section 4.2's calibrated hand-eye, as printed (rotation rounded to 6 digits).
PAPER_HAND_EYE_PRINTED = np.array(
    [
        [0.647394, 0.01769, 0.76195, -46.037782],
        [-0.014428, 0.999836, -0.010954, -4.455687],
        [-0.762019, -0.003901, 0.647543, 413.045474],
        [0.0, 0.0, 0.0, 1.0],
    ]
)

#: The flexible sensor's true ``T_flange_sensor``: the printed matrix on SO(3).
PAPER_T_FLANGE_SENSOR = transform_from_rt(
    orthonormalize(PAPER_HAND_EYE_PRINTED[:3, :3]), PAPER_HAND_EYE_PRINTED[:3, 3]
)


@dataclass(frozen=True)
class SimSensor:
    """One simulated laser-line sensor with its ground truth.

    Attributes
    ----------
    name : str
    kind : str
        ``"flexible"`` or ``"stationary"``.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
    image_size_wh : tuple of int
    laser_normal : ndarray, shape (3,)
        Unit normal of the laser plane, sensor frame (points ``p`` with ``n . p = d``).
    laser_d_mm : float
    T_mount_sensor : ndarray, shape (4, 4)
        Truth: ``T_flange_sensor`` (flexible) or ``T_base_sensor`` (stationary).
    feature_noise_mm : float
        Standard deviation of a feature point's reading per axis (edge/hole extraction).
    thermal_drift_mm_per_k : ndarray, shape (3,)
        How this sensor's readings shift per kelvin of shop temperature (its optics and
        laser mount warm up), sensor frame.
    """

    name: str
    kind: str
    K: FloatArray
    dist: FloatArray
    image_size_wh: tuple[int, int]
    laser_normal: FloatArray
    laser_d_mm: float
    T_mount_sensor: FloatArray
    feature_noise_mm: float
    thermal_drift_mm_per_k: FloatArray

    @property
    def laser_plane(self) -> tuple[FloatArray, float]:
        """``(normal, d)`` of the laser plane in the sensor frame."""
        return self.laser_normal, self.laser_d_mm

    def read_feature(
        self, p_sensor_true: FloatArray, rng: np.random.Generator | None, delta_k: float = 0.0
    ) -> FloatArray:
        """The sensor's reading of a feature at ``p_sensor_true`` (3,), mm, sensor frame,
        at a shop ``delta_k`` warmer than at the calibration.

        With ``rng`` ``None`` the reading has no noise (the noise-free cell).
        """
        reading = np.asarray(p_sensor_true, dtype=float) + delta_k * self.thermal_drift_mm_per_k
        if rng is None or self.feature_noise_mm == 0.0:
            return reading
        return reading + rng.normal(0.0, self.feature_noise_mm, 3)
