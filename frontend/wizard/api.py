"""The wizard's only way to the station: its REST API (``/api/v1``).

:class:`StationApi` wraps the routes the recalibration uses — the cell (``/cell/...``:
state, moves, captures, target drafts with their preview and recording into a session,
plans, offline mode), calibration sessions (create, add sphere scans, solve; a robot
session's scan plan and robot scans, and the cell's background run of that plan) and
calibrations (read, difference, activate, history, rollback). Every failure becomes an
:class:`ApiError` carrying the API's own message and field, which the wizard shows as a
notification.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import httpx

#: Generous: the station may be rendering and fitting on two shared cores.
TIMEOUT_S = 120.0


@dataclass
class ApiError(Exception):
    """An answer other than 2xx, or no answer: the API's message and field."""

    message: str
    status: int = 0
    field: str = ""

    def __str__(self) -> str:
        where = f" (field {self.field})" if self.field else ""
        code = f"HTTP {self.status}: " if self.status else ""
        return f"{code}{self.message}{where}"


class StationApi:
    """A client of the station's API with one key (or none: read-only).

    Parameters
    ----------
    base_url : str
        The API's root, e.g. ``http://127.0.0.1:8000`` (``/api/v1`` is added).
    key : str
        An API key (``X-API-Key``); empty for the read-only view.
    transport : httpx.BaseTransport, optional
        For tests: an in-process transport instead of the network.
    """

    def __init__(
        self, base_url: str, key: str = "", transport: httpx.BaseTransport | None = None
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.key = key.strip()
        headers = {"X-API-Key": self.key} if self.key else {}
        self._http = httpx.Client(
            base_url=f"{self.base_url}/api/v1",
            headers=headers,
            timeout=TIMEOUT_S,
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def _call(self, method: str, path: str, **kwargs: Any) -> Any:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ApiError(f"the station at {self.base_url} does not answer: {exc}") from exc
        if response.is_success:
            return response.json()
        try:
            body = response.json()
        except ValueError:
            body = {}
        if not isinstance(body, dict):
            body = {}
        message = body.get("error") or body.get("detail") or response.reason_phrase
        raise ApiError(str(message), response.status_code, str(body.get("field") or ""))

    def _dict(self, method: str, path: str, **kwargs: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self._call(method, path, **kwargs)
        return answer

    def _list(self, method: str, path: str, **kwargs: Any) -> list[dict[str, Any]]:
        answer: list[dict[str, Any]] = self._call(method, path, **kwargs)
        return answer

    # --- the cell --------------------------------------------------------------------
    def cell_state(self) -> dict[str, Any]:
        return self._dict("GET", "/cell/state")

    def connect(self) -> dict[str, Any]:
        return self._dict("POST", "/cell/connect")

    def move(self, T_base_flange: list[list[float]]) -> dict[str, Any]:
        return self._dict("POST", "/cell/move", json={"T_base_flange": T_base_flange})

    def capture_profile(self, sensor: str, sphere: str | None = None) -> dict[str, Any]:
        body: dict[str, Any] = {"sensor": sensor}
        if sphere is not None:
            body["sphere"] = sphere
        return self._dict("POST", "/cell/capture/profile", json=body)

    def capture_target(self, sensor: str) -> dict[str, Any]:
        """Both images of a target capture for ``sensor``, kept by the cell as a draft."""
        return self._dict("POST", "/cell/target-drafts", json={"sensor": sensor})

    def preview_targets(self, calibration_id: int, drafts: list[int]) -> list[dict[str, Any]]:
        """The cell's Eq. 23 of its drafts with hand-eye ``calibration_id`` (stores nothing):
        the preview of step 3."""
        body = {"calibration_id": calibration_id, "drafts": drafts}
        return self._list("POST", "/cell/target-drafts/preview", json=body)

    def record_targets(self, session_id: int, drafts: list[int]) -> dict[str, Any]:
        """The cell's drafts added to stationary session ``session_id`` (images and all)."""
        body = {"session_id": session_id, "drafts": drafts}
        return self._dict("POST", "/cell/target-drafts/record", json=body)

    def scan_plan(self, extra: int = 0) -> dict[str, Any]:
        return self._dict("GET", "/cell/scan-plan", params={"extra": extra})

    def target_plan(self) -> dict[str, Any]:
        return self._dict("GET", "/cell/target-plan")

    def start_robot_scans(
        self, joints_deg: list[list[float]], spheres: list[str]
    ) -> dict[str, Any]:
        """Run a robot scan plan on the cell in the background (``/cell/robot-scans``)."""
        return self._dict(
            "POST", "/cell/robot-scans", json={"joints_deg": joints_deg, "spheres": spheres}
        )

    def robot_scans(self, run: int, since: int = 0) -> dict[str, Any]:
        """A robot scan run's progress and its scans from index ``since`` on."""
        return self._dict("GET", f"/cell/robot-scans/{run}", params={"since": since})

    # --- drift checks ------------------------------------------------------------------
    def drift_plan(self, station: str) -> dict[str, Any]:
        """The drift check's scans for the robot model in force."""
        return self._dict("GET", f"/stations/{station}/drift-checks/plan")

    def drift_check(self, station: str, scans: list[dict[str, Any]]) -> dict[str, Any]:
        """Check the robot model in force from ``scans`` (stored, answered whole)."""
        return self._dict("POST", f"/stations/{station}/drift-checks", json={"scans": scans})

    def apply_drift(self, station: str, check_id: int, why: str) -> dict[str, Any]:
        """Put a drift check's update in force (audited)."""
        return self._dict(
            "POST", f"/stations/{station}/drift-checks/{check_id}/apply", json={"why": why}
        )

    def use_recording(self, zipped: bytes) -> dict[str, Any]:
        return self._dict(
            "POST", "/cell/offline", content=zipped, headers={"Content-Type": "application/zip"}
        )

    def use_simulated(self, seed: int = 0) -> dict[str, Any]:
        return self._dict("POST", "/cell/simulated", json={"seed": seed})

    # --- calibrations ----------------------------------------------------------------
    def create_session(self, station: str, kind: str) -> dict[str, Any]:
        return self._dict("POST", f"/stations/{station}/calibration-sessions", json={"kind": kind})

    def add_scan(self, session_id: int, scan: dict[str, Any]) -> dict[str, Any]:
        return self._dict("POST", f"/calibration-sessions/{session_id}/sphere-scans", json=scan)

    def robot_plan(
        self, session_id: int, n_scans: int, calibration_id: int | None = None, seed: int = 0
    ) -> dict[str, Any]:
        body: dict[str, Any] = {"n_scans": n_scans, "seed": seed}
        if calibration_id is not None:
            body["calibration_id"] = calibration_id
        return self._dict("POST", f"/calibration-sessions/{session_id}/robot-plan", json=body)

    def add_robot_scan(self, session_id: int, scan: dict[str, Any]) -> dict[str, Any]:
        return self._dict("POST", f"/calibration-sessions/{session_id}/robot-scans", json=scan)

    def solve_session(
        self, session_id: int, certified_distance_mm: float | None = None
    ) -> list[dict[str, Any]]:
        """Solve a session; a robot session with the spheres' certified centre distance."""
        kwargs: dict[str, Any] = {}
        if certified_distance_mm is not None:
            kwargs["json"] = {"certified_distance_mm": certified_distance_mm}
        return self._list("POST", f"/calibration-sessions/{session_id}/solve", **kwargs)

    def history(self, station: str, sensor: str) -> dict[str, Any]:
        return self._dict("GET", f"/stations/{station}/sensors/{sensor}/calibrations")

    def calibration(self, calibration_id: int) -> dict[str, Any]:
        return self._dict("GET", f"/calibrations/{calibration_id}")

    def difference(self, a: int, b: int) -> dict[str, Any]:
        return self._dict("GET", "/calibrations/diff", params={"a": a, "b": b})

    def activate(self, calibration_id: int, why: str) -> dict[str, Any]:
        return self._dict("POST", f"/calibrations/{calibration_id}/activate", json={"why": why})

    def rollback(self, station: str, sensor: str, why: str) -> dict[str, Any]:
        return self._dict(
            "POST", f"/stations/{station}/sensors/{sensor}/rollback", json={"why": why}
        )

    # --- the robot layer -------------------------------------------------------------
    def robot_models(self, station: str) -> dict[str, Any]:
        """The station's robot models, the one in force, its events and warnings."""
        return self._dict("GET", f"/stations/{station}/robot-models")

    def nominal_preview(self, station: str) -> dict[str, Any]:
        """The predicted loss of going back to the nominal robot."""
        return self._dict("GET", f"/stations/{station}/robot-models/nominal-preview")

    def back_to_nominal(self, station: str, why: str, confirm_loss_mm: float) -> dict[str, Any]:
        return self._dict(
            "POST",
            f"/stations/{station}/robot-models/nominal",
            json={"why": why, "confirm_loss_mm": confirm_loss_mm},
        )
