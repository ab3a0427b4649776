"""A small synthetic station with known ground truth, and products measured on it.

The cell: one flexible sensor and four stationary ones (three on the 3-2-1 locating
points A/B/C, one on an extra point), six feature points. The truth fixes every sensor
pose and where the fixture holds the part (``T_base_work``), so a product with known
deviations from nominal can be turned into the raw readings a PLC would post.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    transform_from_xyzabc,
    transform_points,
)

K = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 512.0], [0.0, 0.0, 1.0]]
FLEXIBLE = "flex"
STATIONARY = ("S1", "S2", "S3", "S4")

#: name, kind, nominal (work, mm), tolerance (mm), sensor, taught pose, RPS role
POINTS: list[tuple[str, str, tuple[float, float, float], float, str, Any, str | None]] = [
    ("A", "slot", (100.0, 50.0, 0.0), 0.5, "S1", None, "A"),
    ("B", "hole", (900.0, 60.0, 0.0), 0.5, "S2", None, "B"),
    ("C", "plane", (500.0, 700.0, 0.0), 0.5, "S3", None, "C"),
    ("P01", "hole", (300.0, 300.0, 20.0), 1.0, FLEXIBLE, [800, 100, 900, 0, 90, 0], None),
    ("P02", "edge", (650.0, 420.0, 35.0), 1.0, FLEXIBLE, [900, 300, 950, 20, 80, 10], None),
    ("P03", "flange", (820.0, 560.0, -15.0), 0.8, "S4", None, None),
]


def _sensor(name: str, kind: str, pose: list[float]) -> dict[str, Any]:
    return {
        "name": name,
        "kind": kind,
        "K": K,
        "image_size_wh": [1280, 1024],
        "laser_plane": {"normal": [0.0, 0.0, 1.0], "d_mm": 200.0},
        "standoff_mm": 200.0,
        "design_pose_xyzabc": pose,
    }


def station_document(name: str = "test_cell") -> dict[str, Any]:
    """A station YAML document that ``backend.station.config`` accepts."""
    joints = [
        {
            "name": f"a{i + 1}",
            "origin_xyz_mm": [0.0, 0.0, 100.0],
            "axis": [0.0, 0.0, 1.0] if i % 2 == 0 else [0.0, 1.0, 0.0],
            "limits_deg": [-170.0, 170.0],
        }
        for i in range(6)
    ]
    holes = [
        [x, y, 6.0 if (x, y) == (20.0, 10.0) else 4.0]
        for y in (-10.0, 10.0)
        for x in (-20.0, 0.0, 20.0)
    ]
    return {
        "name": name,
        "robot": {
            "model": "test",
            "joints": joints,
            "flange": {"origin_xyz_mm": [0.0, 0.0, 80.0]},
            "home_deg": [0.0, -90.0, 90.0, 0.0, 0.0, 0.0],
            "repeatability_mm": 0.05,
        },
        "sensors": [_sensor(FLEXIBLE, "flexible", [0, 0, 150, 0, 0, 0])]
        + [_sensor(s, "stationary", [300.0 * i, 0, 0, 0, 0, 0]) for i, s in enumerate(STATIONARY)],
        "spheres": [{"name": "sphere", "radius_mm": 12.7, "centre_base_mm": [1000, 0, 500]}],
        "target": {
            "rows": 2,
            "cols": 3,
            "holes_front_mm": holes,
            "holes_back_mm": [[-x, y, d] for x, y, d in holes],
            "T_front_back": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, -5], [0, 0, 0, 1]],
            "thickness_mm": 5.0,
            "plate_outline_mm": [[-40, -20], [40, -20], [40, 20], [-40, 20]],
            "design_T_flex_front_xyzabc": [0, 0, 200, 0, 0, 180],
        },
        "panel": {"name": "panel", "size_mm": [1000, 800], "design_T_base_work_xyzabc": [0] * 6},
        "points": [
            {
                "name": n,
                "kind": kind,
                "nominal_work_mm": list(nom),
                "tolerance_mm": tol,
                "sensor": sensor,
                **({"taught_pose_xyzabc": pose} if pose is not None else {}),
                **({"rps": rps} if rps else {}),
            }
            for n, kind, nom, tol, sensor, pose, rps in POINTS
        ],
    }


def station_yaml(name: str = "test_cell") -> str:
    return yaml.safe_dump(station_document(name), sort_keys=False)


@dataclass(frozen=True)
class Truth:
    """The cell as it really is: sensor poses and where the part sits (mm)."""

    T_flange_sensor: FloatArray
    T_base_sensor: dict[str, FloatArray]
    T_base_work: FloatArray
    nominal: dict[str, FloatArray] = field(
        default_factory=lambda: {p[0]: np.array(p[2]) for p in POINTS}
    )


def truth(seed: int = 0) -> Truth:
    rng = np.random.default_rng(seed)

    def pose(centre: list[float], spread: float) -> FloatArray:
        return transform_from_xyzabc(
            np.concatenate(
                [np.array(centre) + rng.uniform(-spread, spread, 3), rng.uniform(-30, 30, 3)]
            )
        )

    return Truth(
        T_flange_sensor=pose([10.0, -5.0, 150.0], 5.0),
        T_base_sensor={s: pose([400.0 * i, 200.0, -300.0], 50.0) for i, s in enumerate(STATIONARY)},
        T_base_work=pose([200.0, -400.0, 100.0], 20.0),
    )


def readings(
    t: Truth, deviation_mm: dict[str, tuple[float, float, float]] | None = None
) -> list[dict[str, Any]]:
    """The raw readings of a product whose points sit at nominal + ``deviation_mm`` (work).

    Deviations of the locating points would move the 3-2-1 frame; tests give them none.
    """
    deviation_mm = deviation_mm or {}
    out = []
    for name, _kind, _nom, _tol, sensor, pose, _rps in POINTS:
        p_work = t.nominal[name] + np.asarray(deviation_mm.get(name, (0.0, 0.0, 0.0)))
        p_base = transform_points(t.T_base_work, p_work)
        if sensor == FLEXIBLE:
            T_base_flange = transform_from_xyzabc(pose)
            p_sensor = transform_points(invert(T_base_flange @ t.T_flange_sensor), p_base)
            out.append(
                {
                    "point": name,
                    "sensor": sensor,
                    "p_sensor_mm": [float(v) for v in p_sensor],
                    "T_base_flange": as_nested_list(T_base_flange),
                }
            )
        else:
            p_sensor = transform_points(invert(t.T_base_sensor[sensor]), p_base)
            out.append({"point": name, "p_sensor_mm": [float(v) for v in p_sensor]})  # no sensor
    return out


def seed_truth(session: Any, t: Truth | None = None, reason: str = "truth") -> None:
    """Import the test cell and put ``t``'s poses (default: :func:`truth`) in force."""
    from backend.services.stations import import_station, spec_from_yaml
    from tests.utils.seed import put_in_force

    t = t or truth()
    poses = {FLEXIBLE: t.T_flange_sensor, **t.T_base_sensor}
    import_station(session, spec_from_yaml(station_yaml()))
    for name in (FLEXIBLE, *STATIONARY):
        put_in_force(session, "test_cell", name, poses[name], who="t", reason=reason)


def seed_store_with_plc_key(url: str) -> str:
    """The store at ``url`` with the test cell's true poses in force (:func:`seed_truth`)
    and a PLC key, which it returns: what a server started on that store serves."""
    from backend.services.keys import create_key
    from db.session import make_engine, make_sessionmaker, transaction

    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        seed_truth(session, reason="seed")
        key = create_key(session, "plc")[1]
    engine.dispose()
    return key
