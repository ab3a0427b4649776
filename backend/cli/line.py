"""``hvi sim line``: a simulated PLC bridge posting the simulated cell's products over REST.

Each cycle it measures one product on the simulated cell (``SimulatedCell.measure_product``)
and posts its raw readings to ``POST /api/v1/products/{serial}/measurements`` with an
``Idempotency-Key``, retrying the same key while the station is unreachable or answers 503,
as a real bridge must. One product in ``--cmm-every`` (default 20, as a plant samples) is
also measured by the simulated CMM and its result imported as CSV, with ``--cmm-key`` (a
quality key; the PLC's key may not import CMM results). After every ``--drift-every``
products (default: the station YAML's ``drift_check.every_n_products``; 0: never) the
bridge runs a drift check between products: it reads the plan
(``GET /stations/{s}/drift-checks/plan``), scans both spheres at the plan's joints on the
cell as warm as that product's day, and posts the stripes (``POST .../drift-checks``); the
station answers the verdict and, configured so, puts the update in force.

With ``--study type1 --repeats 50`` or ``--study grr --parts 10 --repeats 3`` the bridge
runs a measurement system analysis instead (:func:`run_study`): the cell measures the
same part again and again (``SimulatedCell.measure_product(..., repeat=k)``: clamped
anew, its own robot and sensor noise), posts each measurement as the next cycle of the
part's serial, and asks the station for the study (``POST /stations/{s}/msa-studies``,
with ``--cmm-key``, a quality key); a Type-1 study's master part gets its reference from
the simulated CMM, as a plant's master part from its calibration certificate.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

import httpx
import typer

RETRY_S = 2.0


def _post(
    client: httpx.Client,
    url: str,
    headers: dict[str, str],
    sleep: Callable[[float], None],
    **kwargs: Any,
) -> httpx.Response:
    """POST until the station answers something else than unreachable or 503."""
    while True:
        try:
            response = client.post(url, headers=headers, **kwargs)
        except httpx.TransportError as exc:
            typer.echo(f"station unreachable ({exc.__class__.__name__}), retrying", err=True)
            sleep(RETRY_S)
            continue
        if response.status_code != 503:
            return response
        sleep(float(response.headers.get("Retry-After", RETRY_S)))


def run_line(
    client: httpx.Client,
    key: str,
    *,
    seed: int = 0,
    count: int | None = None,
    first: int = 0,
    every_s: float = 60.0,
    cmm_key: str | None = None,
    cmm_every: int = 20,
    station_path: Path | None = None,
    sleep: Callable[[float], None] = time.sleep,
    drift_every: int | None = None,
) -> list[dict[str, Any]]:
    """Post ``count`` products from index ``first`` (forever when ``None``); their answers."""
    from backend.sim.cell import SimulatedCell
    from backend.station.config import load_station

    station = load_station(station_path) if station_path is not None else load_station()
    cell = SimulatedCell(station, seed)
    answers = []
    i = first
    end = None if count is None else first + count
    while end is None or i < end:
        serial = f"SIM{seed:03d}-{i:06d}"
        reading = cell.measure_product(serial, seed=i, day=i * every_s / 86400.0)
        body = {
            "station": station.name,
            "cycle": 1,
            "measured_at": datetime.now(UTC).isoformat(),
            "readings": reading.as_json()["readings"],
        }
        response = _post(
            client,
            f"/api/v1/products/{serial}/measurements",
            {"X-API-Key": key, "Idempotency-Key": f"{serial}-1"},
            sleep,
            json=body,
        )
        if response.status_code != 201:
            typer.echo(f"{serial}: refused {response.status_code} {response.text}", err=True)
            raise typer.Exit(1)
        answer = response.json()
        answers.append(answer)
        nok = [p["point"] for p in answer["points"] if not p["ok"]]
        typer.echo(f"{serial}: {'OK' if answer['ok'] else 'NOK ' + ', '.join(nok)}")
        if cmm_key is not None and i % cmm_every == 0:
            lines = ["serial,point,x,y,z"] + [
                f"{serial},{point},{xyz[0]!r},{xyz[1]!r},{xyz[2]!r}"
                for point, xyz in ((p, [float(v) for v in c]) for p, c in
                                   cell.cmm_measure(serial, seed=i).items())
            ]  # fmt: skip
            cmm = _post(
                client,
                f"/api/v1/stations/{station.name}/cmm-results?format=csv",
                {"X-API-Key": cmm_key, "Content-Type": "text/plain"},
                sleep,
                content="\n".join(lines) + "\n",
            )
            if cmm.status_code != 201:
                typer.echo(f"{serial}: CMM refused {cmm.status_code} {cmm.text}", err=True)
            else:
                typer.echo(f"{serial}: CMM result imported")
        i += 1
        n_drift = station.drift_check.every_n_products if drift_every is None else drift_every
        if n_drift > 0 and i % n_drift == 0:
            drift_check(client, key, cell, (i - 1) * every_s / 86400.0, sleep)
        if end is None or i < end:
            sleep(every_s)
    return answers


def run_study(
    client: httpx.Client,
    key: str,
    quality_key: str,
    study: str,
    *,
    seed: int = 0,
    parts: int = 10,
    repeats: int = 3,
    every_s: float = 60.0,
    station_path: Path | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    """An MSA study on the simulated cell: ``type1``, one master part measured ``repeats``
    times, or ``grr``, ``parts`` parts measured ``repeats`` times each; every measurement
    posted as a cycle of its part's serial, then the study asked of the station. Its
    answer (``docs/api.md``, MSA studies)."""
    from backend.sim.cell import SimulatedCell
    from backend.station.config import load_station

    station = load_station(station_path) if station_path is not None else load_station()
    cell = SimulatedCell(station, seed)
    n_parts = 1 if study == "type1" else parts
    serials = [
        f"SIM{seed:03d}-MASTER" if study == "type1" else f"SIM{seed:03d}-GRR{k:02d}"
        for k in range(n_parts)
    ]
    count = 0
    for k, serial in enumerate(serials):
        for repeat in range(repeats):
            day = count * every_s / 86400.0
            reading = cell.measure_product(serial, seed=k, day=day, repeat=repeat)
            cycle = repeat + 1
            response = _post(
                client,
                f"/api/v1/products/{serial}/measurements",
                {"X-API-Key": key, "Idempotency-Key": f"{serial}-{cycle}"},
                sleep,
                json={
                    "station": station.name,
                    "cycle": cycle,
                    "measured_at": datetime.now(UTC).isoformat(),
                    "readings": reading.as_json()["readings"],
                },
            )
            if response.status_code != 201:
                typer.echo(
                    f"{serial}#{cycle}: refused {response.status_code} {response.text}", err=True
                )
                raise typer.Exit(1)
            count += 1
            typer.echo(f"{serial}#{cycle}: measured")
    body: dict[str, Any] = {"study": study, "note": f"hvi sim line --study {study}, seed {seed}"}
    if study == "type1":
        body["serial"] = serials[0]
        body["reference_mm"] = {
            name: [float(v) for v in xyz] for name, xyz in cell.cmm_measure(serials[0], 0).items()
        }
    else:
        body["serials"] = serials
    response = _post(
        client,
        f"/api/v1/stations/{station.name}/msa-studies",
        {"X-API-Key": quality_key},
        sleep,
        json=body,
    )
    if response.status_code != 201:
        typer.echo(f"study refused {response.status_code} {response.text}", err=True)
        raise typer.Exit(1)
    answer: dict[str, Any] = response.json()
    typer.echo(_study_summary(answer))
    return answer


def _study_summary(study: dict[str, Any]) -> str:
    """The study's verdict, its counts and its five worst vectors, for people."""
    counts = ", ".join(f"{n} {what}" for what, n in study["counts"].items() if n)
    lines = [f"MSA study {study['id']} ({study['study']}): {study['verdict']} ({counts})"]
    for v in [v for v in study["vectors"] if v["verdict"] is not None][:5]:
        if study["study"] == "grr":
            lines.append(
                f"  {v['point']}.{v['axis']}: %GRR {v['grr_percent_tolerance']:.1f} of "
                f"{v['tolerance_mm']:g} mm, ndc {v['ndc']}, EV {v['ev_mm'] * 1000:.1f} um, "
                f"PV {v['pv_mm'] * 1000:.1f} um: {v['verdict']}"
            )
        else:
            lines.append(
                f"  {v['point']}.{v['axis']}: Cg {v['cg']:.2f}, Cgk {v['cgk']:.2f}, "
                f"s {v['std_mm'] * 1000:.1f} um, bias {v['bias_mm'] * 1000:.1f} um: {v['verdict']}"
            )
    return "\n".join(lines)


def drift_check(
    client: httpx.Client,
    key: str,
    cell: Any,
    day: float,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any] | None:
    """One drift check between products: the station's plan scanned on ``cell`` (a
    :class:`~backend.sim.cell.SimulatedCell`) on shop ``day``, the stripes the sphere fit
    takes posted; the station's answer (``None`` when it refuses)."""
    from backend.engine.errors import InputError
    from backend.engine.sphere_fit import sphere_centre_from_profile
    from backend.services.cell import profile_json

    station = cell.station
    headers = {"X-API-Key": key}
    plan = client.get(f"/api/v1/stations/{station.name}/drift-checks/plan", headers=headers)
    if plan.status_code != 200:
        typer.echo(f"drift check: no plan ({plan.status_code} {plan.text})", err=True)
        return None
    body = plan.json()
    cell.set_day(day)
    flexible = station.flexible_sensor
    radius = {s.name: s.radius_mm for s in station.spheres}
    scans = []
    for joints, sphere in zip(body["joints_deg"], body["spheres"], strict=True):
        cell.move_joints(joints)
        profile = cell.capture_profile(flexible.name)
        try:
            sphere_centre_from_profile(
                profile, radius[sphere], laser_plane=flexible.laser_plane.as_tuple()
            )
        except InputError:
            continue
        scans.append(
            {
                "sphere": sphere,
                "joints_deg": [float(v) for v in cell.robot.joints_deg],
                "profile_mm": profile_json(profile),
            }
        )
    response = _post(
        client,
        f"/api/v1/stations/{station.name}/drift-checks",
        {**headers, "Content-Type": "application/json"},
        sleep,
        json={"scans": scans},
    )
    if response.status_code != 201:
        typer.echo(f"drift check refused {response.status_code} {response.text}", err=True)
        return None
    check: dict[str, Any] = response.json()
    typer.echo(
        f"drift check {check['id']}: {check['verdict']} {check['residual_rms_mm']:.3f} mm RMS"
        f" (limit {check['limit_mm']:g} mm)"
        + (", update in force" if check["applied"] else "")
        + (f", ALARM: {check['alarm']}" if check["alarm"] else "")
    )
    return check


def line(
    url: Annotated[str, typer.Option(help="The station's base URL, e.g. http://127.0.0.1:8000")],
    key: Annotated[str, typer.Option(help="A PLC API key (hvi keys create --role plc).")],
    every: Annotated[float, typer.Option(min=0.0, help="Seconds between products.")] = 60.0,
    seed: Annotated[int, typer.Option(help="Seed of the simulated cell.")] = 0,
    count: Annotated[int | None, typer.Option(min=1, help="Stop after N products.")] = None,
    first: Annotated[
        int, typer.Option(min=0, help="Index of the first product (continue an earlier run).")
    ] = 0,
    cmm_key: Annotated[
        str | None, typer.Option(help="A quality key: import a CMM result every --cmm-every.")
    ] = None,
    cmm_every: Annotated[int, typer.Option(min=1, help="Products per CMM sample.")] = 20,
    station: Annotated[
        Path | None, typer.Option(help="Station YAML of the cell (default: the paper's cell).")
    ] = None,
    drift_every: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="Products between drift checks (default: the station YAML's"
            " drift_check.every_n_products; 0: never).",
        ),
    ] = None,
    study: Annotated[
        str | None,
        typer.Option(
            help="Run an MSA study instead: type1 (a master part measured --repeats times)"
            " or grr (--parts parts x --repeats); needs --cmm-key (a quality key)."
        ),
    ] = None,
    parts: Annotated[int, typer.Option(min=2, help="Parts of a grr study.")] = 10,
    repeats: Annotated[
        int | None, typer.Option(min=2, help="Measurements a part (type1: 50, grr: 3).")
    ] = None,
) -> None:
    """Post the simulated cell's products to a station, as the line's PLC bridge does."""
    if study is not None:
        if study not in ("type1", "grr"):
            typer.echo(json.dumps({"error": "use type1 or grr", "field": "study"}), err=True)
            raise typer.Exit(2)
        if cmm_key is None:
            typer.echo(
                json.dumps({"error": "a study needs a quality key", "field": "cmm_key"}), err=True
            )
            raise typer.Exit(2)
        with httpx.Client(base_url=url.rstrip("/"), timeout=60) as client:
            run_study(
                client, key, cmm_key, study, seed=seed, parts=parts,
                repeats=repeats if repeats is not None else 50 if study == "type1" else 3,
                every_s=every, station_path=station,
            )  # fmt: skip
        return
    with httpx.Client(base_url=url.rstrip("/"), timeout=30) as client:
        run_line(
            client, key, seed=seed, count=count, first=first, every_s=every, cmm_key=cmm_key,
            cmm_every=cmm_every, station_path=station, drift_every=drift_every,
        )  # fmt: skip


def register(sim_app: typer.Typer) -> None:
    """Add ``line`` to the ``hvi sim`` group."""
    sim_app.command("line")(line)
