"""The solver contract (``../shared/CONTRACT.md``): JSON bodies in, JSON-safe answers out.

:func:`solve` reads a body of kind ``flexible``, ``stationary``, ``workpiece`` or
``accuracy`` or ``msa``, checks every field (an :class:`InputError` names the offending one), runs
the engine's solver and returns a dict that ``json.dumps`` accepts with no NaN or infinity.
It is the one place in the engine that reads files: images named in a body, relative to
the body's own file (``base_dir``); over REST there is no ``base_dir`` and the bytes come
as ``image_base64`` instead.

Raw inputs go to the sensing steps: a scan's ``profile_mm`` to
:func:`backend.engine.sphere_fit.sphere_centre_from_profile`, a camera's image to
:func:`backend.engine.holes.hole_centres_from_image`, with the camera's
``face_toward_camera`` (which side of its face it sees: the one match of a pattern
symmetric about its marker; given with hole centres, their pose must agree). When a stripe
cannot tell which side of the laser plane the sphere centre is on (the plane passes
through the sensor origin) and the body gives no ``centre_side``, both sides are solved
and the one whose scans agree better (lower residual RMS) is kept and reported. The
default method uses each stripe for what it fixes (:func:`_flexible`); ``method: "paper"``
refuses at the first it cannot use.
"""

from __future__ import annotations

import base64
import binascii
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.engine.accuracy import evaluate_accuracy
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, as_nested_list, parse_pose, parse_vector
from backend.engine.handeye import HandEyeResult, relabel_scans, solve_flexible
from backend.engine.msa import gauge_rr, type1_study
from backend.engine.stationary import solve_stationary
from backend.engine.workpiece import solve_321, solve_rps

KINDS = ("flexible", "stationary", "workpiece", "accuracy", "msa")
#: When both sides of the laser plane are tried, a side is "clearly" better only if its
#: residual RMS is below this fraction of the other's; else the answer warns.
SIDE_CLEAR_RATIO = 0.5
#: Largest magnitude of any number in a body (mm, px, 1/px^k): 1000 km. Beyond it the
#: products in the solvers overflow; no cell measures such values.
MAX_ABS_VALUE = 1e9


def solve(kind: str, body: Mapping[str, Any], base_dir: Path | None = None) -> dict[str, Any]:
    """Answer one contract command.

    Parameters
    ----------
    kind : {"flexible", "stationary", "workpiece", "accuracy", "msa"}
    body : mapping
        The command's JSON body (``CONTRACT.md``).
    base_dir : Path, optional
        Directory that relative file paths in ``body`` start from (the JSON file's);
        ``None`` over REST, where files come as ``*_base64``.

    Raises
    ------
    InputError
        With the offending field, for anything the contract refuses.
    """
    if kind not in KINDS:
        raise InputError(f"unknown command {kind!r}; use one of {list(KINDS)}", "kind")
    if not isinstance(body, Mapping):
        raise InputError("the body must be a JSON object", "")
    where = first_number_path(body, _out_of_range)
    if where is not None:
        raise InputError(f"a number beyond +-{MAX_ABS_VALUE:g} (mm, px): not a measurement", where)
    try:
        answer = _SOLVERS[kind](body, base_dir)
    except np.linalg.LinAlgError as exc:
        raise InputError(f"numerically degenerate input ({exc})", kind) from exc
    return _json_safe(answer, kind)


def first_number_path(value: Any, bad: Callable[[float], bool], path: str = "") -> str | None:
    """Path (``"scans[2].T_base_flange[0][3]"``) of the first number of a parsed JSON
    document for which ``bad`` is true, else ``None``; booleans are not numbers here."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return path if bad(value) else None
    if isinstance(value, Mapping):
        items: Any = ((f"{path}.{k}" if path else str(k), v) for k, v in value.items())
    elif isinstance(value, list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(value))
    else:
        return None
    for where, item in items:
        found = first_number_path(item, bad, where)
        if found is not None:
            return found
    return None


def _out_of_range(value: float) -> bool:
    """A number whose size no cell can have (mm, px)."""
    return abs(value) > MAX_ABS_VALUE


# --- field readers --------------------------------------------------------------------


def _get(body: Mapping[str, Any], key: str, field: str) -> Any:
    if key not in body or body[key] is None:
        raise InputError("this field is required", field)
    return body[key]


def _object(value: Any, field: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise InputError("expected a JSON object", field)
    return value


def _list(value: Any, field: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise InputError("expected a non-empty list", field)
    return value


def _array(value: Any, field: str, shape: tuple[int | None, ...]) -> FloatArray:
    """A finite float array of ``shape`` (``None`` = any length)."""
    if isinstance(value, (str, bytes, Mapping)):
        raise InputError("expected numbers", field)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError("expected numbers (no nulls or strings)", field) from exc
    if arr.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = "x".join("N" if s is None else str(s) for s in shape)
        raise InputError(f"expected shape {want}, got {'x'.join(map(str, arr.shape))}", field)
    if not np.all(np.isfinite(arr)):
        raise InputError("NaN or infinite value", field)
    return arr


def _positive(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError("expected a number", field)
    if not math.isfinite(value) or value <= 0:
        raise InputError("must be a positive finite number", field)
    return float(value)


def _method(body: Mapping[str, Any], allowed: tuple[str, ...], default: str) -> str:
    method = body.get("method")
    if method is None:
        return default
    if method not in allowed:
        raise InputError(f"unknown method {method!r}; use one of {list(allowed)}", "method")
    return str(method)


def _direction(value: Any, field: str) -> FloatArray:
    v = parse_vector(value, field)
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise InputError("a direction must not be zero", field)
    return v / norm


def _profile(value: Any, field: str) -> FloatArray:
    """A stripe: rows of [x, y, z] or null (NaN rows); a row partly null or NaN is
    refused naming it (the contract's missing point is a whole ``null`` row)."""
    rows = _list(value, field)
    out = np.full((len(rows), 3), np.nan)
    for k, row in enumerate(rows):
        if row is None:
            continue
        if (
            isinstance(row, list)
            and len(row) == 3
            and any(v is None or (isinstance(v, float) and math.isnan(v)) for v in row)
        ):
            raise InputError(
                f"row {k} is partly missing (a null or NaN coordinate): a missing point is "
                "a whole null row",
                f"{field}[{k}]",
            )
        out[k] = _array(row, f"{field}[{k}]", (3,))
    return out


# --- flexible ---------------------------------------------------------------------


def _flexible(body: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    """The flexible hand-eye from the body's scans.

    With ``method: "paper"`` every stripe must give a whole centre (the paper's rules: a
    stripe it cannot use refuses the set). The default uses each scan for what it fixes:
    a stripe near the equator joins with its in-plane centre only; a stripe that gives
    no centre (too few arc points, too short an arc, too near the rim, a circle larger
    than the sphere, points off the plane) is left out with a warning naming it and why;
    the set is refused only when what remains is below the method's minimum. The answer's
    ``scans_used`` says, per scan, how it was used.
    """
    method = _method(body, ("paper", "default"), "default")
    scans = _list(_get(body, "scans", "scans"), "scans")
    side = (
        None if body.get("centre_side") is None else _direction(body["centre_side"], "centre_side")
    )
    poses, motions, centres = [], [], {}
    profiles: dict[int, FloatArray] = {}
    for i, raw in enumerate(scans):
        scan = _object(raw, f"scans[{i}]")
        poses.append(
            parse_pose(
                _get(scan, "T_base_flange", f"scans[{i}].T_base_flange"),
                f"scans[{i}].T_base_flange",
            )
        )
        motion = _get(scan, "motion", f"scans[{i}].motion")
        if motion not in ("translation", "rotation"):
            raise InputError("motion must be 'translation' or 'rotation'", f"scans[{i}].motion")
        motions.append(str(motion))
        has_profile, has_centre = (
            scan.get("profile_mm") is not None,
            scan.get("centre_mm") is not None,
        )
        if has_profile == has_centre:
            raise InputError("give exactly one of profile_mm and centre_mm", f"scans[{i}]")
        if has_centre:
            centres[i] = parse_vector(scan["centre_mm"], f"scans[{i}].centre_mm")
        else:
            profiles[i] = _profile(scan["profile_mm"], f"scans[{i}].profile_mm")
    T_base_flange = np.array(poses)
    n = len(scans)
    if not profiles:
        x = np.array([centres[i] for i in range(n)])
        result = solve_flexible(T_base_flange, x, motions, method)
        return _flexible_answer(result, side, [], list(range(n)), {}, {}, n)
    radius = _positive(_get(body, "sphere_radius_mm", "sphere_radius_mm"), "sphere_radius_mm")
    from backend.engine.sphere_fit import SphereFit, sphere_centre_from_profile

    fits: dict[int, SphereFit] = {}
    excluded: dict[int, str] = {}
    for i, points in profiles.items():
        field = f"scans[{i}].profile_mm"
        try:
            fits[i] = sphere_centre_from_profile(
                points,
                radius,
                centre_side=side,
                field=field,
                in_plane_near_equator=method == "default",
            )
        except InputError as exc:
            if method == "paper" or not exc.field.startswith(field):
                raise
            excluded[i] = exc.message
    kept = [i for i in range(n) if i not in excluded]
    in_plane = {i: fits[i].plane_normal for i in fits if not fits[i].offset_determined}
    if len(kept) - len(in_plane) < 4:
        reasons = "; ".join(
            [f"scan {i} left out: {why}" for i, why in excluded.items()]
            + [
                f"scan {i} near the equator fixes the centre only within its plane"
                for i in in_plane
            ]
        )
        raise InputError(
            f"only {len(kept) - len(in_plane)} of {n} scans give a whole sphere centre, the "
            f"method needs at least 4 ({reasons})",
            f"scans[{min([*excluded, *in_plane])}].profile_mm",
        )
    warnings = [
        f"scan {i} left out: {why} (its stripe gives no sphere centre; retake it if you can)"
        for i, why in excluded.items()
    ] + [
        f"scan {i} used within its laser plane only: the stripe is near the sphere's "
        f"equator (plane {fits[i].offset_mm:.3f} mm from the centre), where the offset "
        "along the plane's normal is ill-conditioned"
        for i in in_plane
    ]
    sub_in_plane = {kept.index(i): v for i, v in in_plane.items()}
    T_kept = T_base_flange[kept]
    motions_kept = [motions[i] for i in kept]
    # Each stripe weighted by its fit's centre covariance (a given centre: the median
    # stripe's variance in every direction).
    fitted = [max(fits[i].centre_variance_mm2, 1e-12) for i in kept if i in fits]
    covariances = np.array(
        [_fit_covariance(fits[i]) if i in fits else np.median(fitted) * np.eye(3) for i in kept]
    )

    def run(x_kept: FloatArray, cov_kept: FloatArray = covariances) -> HandEyeResult:
        try:
            return solve_flexible(
                T_kept,
                x_kept,
                motions_kept,
                method,
                in_plane=sub_in_plane,
                centre_covariances=cov_kept if method == "default" else None,
            )
        except InputError as exc:
            if len(kept) == n:
                raise
            left = ", ".join(map(str, excluded))
            raise InputError(
                f"{relabel_scans(exc.message, kept)} (scan(s) {left} left out: no centre)",
                relabel_scans(exc.field, kept),
            ) from exc

    def centre(i: int, direction: FloatArray | None = None) -> FloatArray:
        if i in centres:
            return centres[i]
        fit = fits[i]
        if direction is not None and fit.offset_determined and not fit.side_determined:
            return fit.centre_on_side(direction)
        return fit.centre_mm

    undetermined = [i for i, f in fits.items() if not f.side_determined and f.offset_determined]
    if side is not None or not undetermined:
        x = np.array([centre(i) for i in kept])
        reported_side = side
        whole = [i for i in fits if fits[i].offset_determined]
        if reported_side is None and whole:
            first = fits[min(whole)]
            reported_side = _direction(first.centre_mm - first.circle_centre_mm, "centre_side")
        return _flexible_answer(run(x), reported_side, warnings, kept, excluded, in_plane, n)
    reference = fits[undetermined[0]].plane_normal
    tried = []
    failure: InputError | None = None
    for direction in (reference, -reference):
        x = np.array([centre(i, direction) for i in kept])
        cov = covariances.copy()
        for k, i in enumerate(kept):
            fit = fits.get(i)
            if fit is None or not fit.offset_determined or fit.side_determined:
                continue
            if fit.plane_normal @ direction < 0:
                # The offset's sign flips with the side: mirror its covariance.
                mirror = np.eye(3) - 2.0 * np.outer(fit.plane_normal, fit.plane_normal)
                cov[k] = mirror @ cov[k] @ mirror
        try:
            tried.append((run(x, cov), direction))
        except InputError as exc:
            failure = exc
    if not tried:
        assert failure is not None
        raise failure
    tried.sort(key=lambda item: item[0].residual_rms_mm)
    result, direction = tried[0]
    if len(tried) == 2 and result.residual_rms_mm > SIDE_CLEAR_RATIO * tried[1][0].residual_rms_mm:
        warnings.append(
            "centre_side: the two sides of the laser plane fit almost equally well "
            f"({result.residual_rms_mm:.3g} against {tried[1][0].residual_rms_mm:.3g} mm RMS); "
            "give centre_side"
        )
    return _flexible_answer(
        result, direction / np.linalg.norm(direction), warnings, kept, excluded, in_plane, n
    )


def _fit_covariance(fit: Any) -> FloatArray:
    """A stripe's centre covariance (3, 3), held away from singular (1e-12 mm^2)."""
    cov = np.asarray(fit.centre_covariance_mm2, dtype=float)
    return np.asarray(cov + 1e-12 * np.eye(3), dtype=float)


def _flexible_answer(
    result: HandEyeResult,
    side: FloatArray | None,
    warnings: list[str],
    kept: list[int],
    excluded: Mapping[int, str],
    in_plane: Mapping[int, Any],
    n: int,
) -> dict[str, Any]:
    """The contract's answer; ``centres_sensor_mm`` and ``residuals_mm`` hold ``null`` for
    a scan left out. ``scans_used`` (an added field) lists per scan ``used`` (bool),
    ``fixes`` (``"centre"``, ``"in-plane centre"`` or ``null``), ``weight`` (the robust
    weight it had in the solution, 0 when left out) and ``reason``."""
    assert result.centres_sensor_mm is not None
    centres: list[Any] = [None] * n
    residuals: list[Any] = [None] * n
    weights = np.ones(len(kept)) if result.scan_weights is None else np.asarray(result.scan_weights)
    used: list[dict[str, Any]] = [
        {"scan": i, "used": False, "fixes": None, "weight": 0.0, "reason": why}
        for i, why in sorted(excluded.items())
    ]
    for k, i in enumerate(kept):
        centres[i] = [float(v) for v in result.centres_sensor_mm[k]]
        residuals[i] = float(result.residuals_mm[k])
        weight = float(weights[k])
        if weight == 0.0:
            reason = "left out: the paper's solution takes whole sphere centres only"
        elif i in in_plane:
            reason = (
                "stripe near the sphere's equator: its offset along the plane normal is unknown"
            )
        elif weight < 0.5:
            reason = "down-weighted: disagrees with the other scans"
        else:
            reason = ""
        used.append(
            {
                "scan": i,
                "used": weight > 0.0,
                "fixes": None
                if weight == 0.0
                else "in-plane centre"
                if i in in_plane
                else "centre",
                "weight": weight,
                "reason": reason,
            }
        )
    used.sort(key=lambda item: item["scan"])
    return {
        "T_flange_sensor": as_nested_list(result.T_flange_sensor),
        "sphere_centre_base_mm": [float(v) for v in result.sphere_centre_base_mm],
        "centres_sensor_mm": centres,
        "residuals_mm": residuals,
        "residual_rms_mm": float(result.residual_rms_mm),
        "centre_side": None if side is None else [float(v) for v in side],
        "warnings": [*warnings, *(relabel_scans(w, kept) for w in result.warnings)],
        "method": result.method,
        "solution": result.solution,
        "solution_note": relabel_scans(result.solution_note, kept),
        "std_translation_mm": [float(v) for v in result.std_translation_mm],
        "std_rotation_deg": [float(v) for v in result.std_rotation_deg],
        "scans_used": used,
    }


# --- stationary -------------------------------------------------------------------


def _read_image(
    camera: Mapping[str, Any], name: str, base_dir: Path | None
) -> tuple[NDArray[np.uint8], str]:
    if camera.get("image_base64") is not None:
        field = f"{name}.image_base64"
        if not isinstance(camera["image_base64"], str):
            raise InputError("expected a base64 string", field)
        try:
            data = base64.b64decode(camera["image_base64"], validate=True)
        except (binascii.Error, ValueError) as exc:
            raise InputError("not valid base64", field) from exc
    else:
        field = f"{name}.image"
        path = camera["image"]
        if not isinstance(path, str) or not path:
            raise InputError("expected a file path", field)
        if base_dir is None:
            raise InputError("no file access here: send the image bytes as image_base64", field)
        try:
            data = (base_dir / path).read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read {path!r}: {exc.strerror or exc}", field) from exc
    image = (
        cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    )
    if image is None:
        raise InputError("not a readable image (PNG expected)", field)
    if image.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {image.dtype}", field)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    return np.ascontiguousarray(image), field


def _face_toward_camera(camera: Mapping[str, Any], name: str) -> bool | None:
    """The camera's ``face_toward_camera``: ``None`` when not given."""
    value = camera.get("face_toward_camera")
    if value is not None and not isinstance(value, bool):
        raise InputError(
            "expected true or false: whether the +z axis of the face this camera sees "
            "points towards it",
            f"{name}.face_toward_camera",
        )
    return value


def _camera(body: Mapping[str, Any], name: str, holes: FloatArray, base_dir: Path | None):
    camera = _object(_get(body, name, name), name)
    K = _array(_get(camera, "K", f"{name}.K"), f"{name}.K", (3, 3))
    dist = None if camera.get("dist") is None else _array(camera["dist"], f"{name}.dist", (None,))
    facing = _face_toward_camera(camera, name)
    sources = [k for k in ("image", "image_base64", "hole_centres_px") if camera.get(k) is not None]
    if len(sources) != 1:
        raise InputError(
            "give exactly one of image (image_base64 over REST) and hole_centres_px", name
        )
    if sources[0] == "hole_centres_px":
        px = _array(camera["hole_centres_px"], f"{name}.hole_centres_px", (len(holes), 2))
        return K, dist, px, facing, []
    image, field = _read_image(camera, name, base_dir)
    from backend.engine.holes import HoleOptions, hole_centres_from_image

    detection = hole_centres_from_image(
        image,
        K,
        dist,
        holes,
        field=field,
        options=HoleOptions(face_toward_camera=facing),
        side_field=f"{name}.face_toward_camera",
    )
    centres = np.asarray(detection.centres_px, dtype=float)
    return K, dist, centres, facing, list(detection.warnings)


def _check_face_side(T_cam_face: FloatArray, facing: bool | None, name: str, face: str) -> None:
    """Refuse hole centres whose pose turns the face the other way than the camera says."""
    if facing is None:
        return
    # The face's +z axis points towards the camera when the camera centre is on its side.
    toward = bool(T_cam_face[:3, 2] @ T_cam_face[:3, 3] < 0)
    if toward != facing:
        said, seen = ("towards", "away from") if facing else ("away from", "towards")
        raise InputError(
            f"the hole centres put the {face} face's +z axis pointing {seen} the camera, but "
            f"face_toward_camera says {said} it: the centres are in mirrored order or the "
            "camera sees the other face",
            f"{name}.face_toward_camera",
        )


def _stationary(body: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    method = _method(body, ("paper", "default"), "default")
    T_base_flange = parse_pose(_get(body, "T_base_flange", "T_base_flange"), "T_base_flange")
    T_flange_flex = parse_pose(_get(body, "T_flange_flex", "T_flange_flex"), "T_flange_flex")
    target = _object(_get(body, "target", "target"), "target")
    front = _array(
        _get(target, "holes_front_mm", "target.holes_front_mm"), "target.holes_front_mm", (None, 3)
    )
    back = _array(
        _get(target, "holes_back_mm", "target.holes_back_mm"), "target.holes_back_mm", (None, 3)
    )
    if back.shape != front.shape:
        raise InputError(
            f"must list the same {len(front)} holes as holes_front_mm", "target.holes_back_mm"
        )
    T_front_back = parse_pose(
        _get(target, "T_front_back", "target.T_front_back"), "target.T_front_back"
    )
    K_flex, dist_flex, px_flex, facing_flex, w_flex = _camera(body, "flex", front, base_dir)
    K_stat, dist_stat, px_stat, facing_stat, w_stat = _camera(body, "stationary", back, base_dir)
    result = solve_stationary(
        T_base_flange,
        T_flange_flex,
        front,
        back,
        T_front_back,
        K_flex,
        dist_flex,
        px_flex,
        K_stat,
        dist_stat,
        px_stat,
        method,
    )
    _check_face_side(result.T_flex_front, facing_flex, "flex", "front")
    _check_face_side(result.T_sensor_back, facing_stat, "stationary", "back")
    return {
        "T_base_sensor": as_nested_list(result.T_base_sensor),
        "T_flex_front": as_nested_list(result.T_flex_front),
        "T_sensor_back": as_nested_list(result.T_sensor_back),
        "hole_centres_px": {"flex": as_nested_list(px_flex), "stationary": as_nested_list(px_stat)},
        "reprojection_rms_px": {k: float(v) for k, v in result.reprojection_rms_px.items()},
        "warnings": [*w_flex, *w_stat, *result.warnings],
        "method": method,
    }


# --- workpiece and accuracy ---------------------------------------------------------


def _workpiece(body: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    method = _method(body, ("penalty", "so3"), "penalty")
    nominal = _object(_get(body, "nominal_work_mm", "nominal_work_mm"), "nominal_work_mm")
    measured = _object(_get(body, "measured_base_mm", "measured_base_mm"), "measured_base_mm")
    if body.get("axes") is None:
        result = solve_321(nominal, measured, method)
    else:
        axes = _object(body["axes"], "axes")
        for name, chosen in axes.items():
            if not isinstance(chosen, str):
                raise InputError("expected a string of axes such as 'yz'", f"axes.{name}")
        result = solve_rps(nominal, measured, {str(k): str(v) for k, v in axes.items()}, method)
    return {
        "T_work_base": as_nested_list(result.T_work_base),
        "residuals_mm": {k: [float(c) for c in v] for k, v in result.residuals_mm.items()},
        "warnings": list(result.warnings),
        "method": result.method,
    }


def _accuracy(body: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    points = _list(_get(body, "points", "points"), "points")
    for k, name in enumerate(points):
        if not isinstance(name, str) or not name:
            raise InputError("a point name is a non-empty string", f"points[{k}]")
    hybrid = _array(_get(body, "hybrid_mm", "hybrid_mm"), "hybrid_mm", (None, len(points), 3))
    cmm = _array(_get(body, "cmm_mm", "cmm_mm"), "cmm_mm", hybrid.shape)
    offsets = None
    if body.get("offsets_mm") is not None:
        offsets = _array(body["offsets_mm"], "offsets_mm", (len(points), 3))
    return evaluate_accuracy(points, hybrid, cmm, offsets).as_contract()


def _msa(body: Mapping[str, Any], base_dir: Path | None) -> dict[str, Any]:
    """A Type-1 study or a gauge R&R (``backend.engine.msa``), by the body's ``study``."""
    study = _get(body, "study", "study")
    if study not in ("type1", "grr"):
        raise InputError(f"unknown study {study!r}; use 'type1' or 'grr'", "study")
    values = _get(body, "values_mm", "values_mm")
    tolerance = _get(body, "tolerance_mm", "tolerance_mm")
    if study == "type1":
        reference = _get(body, "reference_mm", "reference_mm")
        return type1_study(values, reference, tolerance).as_contract()
    return gauge_rr(values, tolerance).as_contract()


_SOLVERS = {
    "flexible": _flexible,
    "stationary": _stationary,
    "workpiece": _workpiece,
    "accuracy": _accuracy,
    "msa": _msa,
}


def _json_safe(value: Any, kind: str) -> Any:
    """``value`` with numpy scalars as Python numbers; a non-finite number is refused,
    since the contract never answers NaN (it would mean a degenerate solve slipped by)."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v, kind) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v, kind) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise InputError("the input is degenerate: the solution is not finite", kind)
        return float(value)
    return value
