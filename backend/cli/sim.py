"""``hvi sim export``, ``hvi sim study`` and ``hvi sim month``: the simulated cell from the
command line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from backend.engine.errors import InputError
from backend.station.config import StationConfig, load_station

sim_app = typer.Typer(
    name="sim",
    help="The simulated cell: calibration sets and the accuracy study.",
    no_args_is_help=True,
)


StationOption = Annotated[
    Path | None, typer.Option(help="Station YAML of the cell (default: the paper's cell).")
]
ScaleOption = Annotated[
    float,
    typer.Option(min=0.1, max=1.0, help="Camera resolution scale (same field of view): faster."),
]


def _station(path: Path | None, image_scale: float) -> StationConfig:
    station = load_station(path) if path is not None else load_station()
    return station if image_scale == 1.0 else station.with_image_scale(image_scale)


@sim_app.command("export")
def export(
    directory: Annotated[Path, typer.Argument(help="Folder to write (created if needed).")],
    seed: Annotated[int, typer.Option(help="Seed of the simulated cell.")] = 0,
    products: Annotated[int, typer.Option(min=1, help="Products to measure and export.")] = 3,
    station: StationOption = None,
    image_scale: ScaleOption = 1.0,
) -> None:
    """Write a full calibration set (contract JSON, images, profiles) and truth.json."""
    from backend.sim.export import export_calibration_set

    try:
        summary = export_calibration_set(
            directory, seed, products, station=_station(station, image_scale)
        )
    except InputError as exc:
        typer.echo(json.dumps(exc.as_json()), err=True)
        raise typer.Exit(2) from exc
    typer.echo(json.dumps(summary))


@sim_app.command("study")
def study(
    seed: Annotated[int, typer.Option(help="Seed of the simulated cell.")] = 0,
    compensate: Annotated[int, typer.Option(min=2, help="Products that fix the offsets.")] = 10,
    evaluate: Annotated[int, typer.Option(min=3, help="Products evaluated afterwards.")] = 30,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    station: StationOption = None,
    image_scale: ScaleOption = 1.0,
    robot: Annotated[
        bool,
        typer.Option(
            "--robot/--no-robot",
            help="Also calibrate the robot from sphere scans (issue 9) and report its bins "
            "without CMM offsets.",
        ),
    ] = True,
    robot_scans: Annotated[
        int, typer.Option(min=12, help="Sphere scans of the robot calibration's plan.")
    ] = 60,
) -> None:
    """Calibrate the simulated cell, compensate, and print the accuracy before and after
    (paper's flow), and with the robot calibration and no CMM offsets."""
    from backend.sim.study import METHODS, format_report, run_study

    methods = (*METHODS, "robot") if robot else METHODS
    try:
        report = run_study(
            seed,
            compensate,
            evaluate,
            methods=methods,
            station=_station(station, image_scale),
            robot_scans=robot_scans,
        )
    except InputError as exc:
        typer.echo(json.dumps(exc.as_json()), err=True)
        raise typer.Exit(2) from exc
    typer.echo(json.dumps(report) if as_json else format_report(report))


@sim_app.command("month")
def month(
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulated cell.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    days: Annotated[int, typer.Option(min=1, help="Production days (7 a week).")] = 28,
    per_day: Annotated[int, typer.Option(min=1, help="Products a day.")] = 24,
    swap_day: Annotated[
        int,
        typer.Option(min=0, help="Day the flexible sensor is replaced, recalibrated (0: never)."),
    ] = 10,
    knock_day: Annotated[
        int, typer.Option(min=0, help="Day a stationary sensor is knocked, mid-day (0: never).")
    ] = 20,
    knock_sensor: Annotated[str, typer.Option(help="The stationary sensor knocked.")] = "S07",
    reference_products: Annotated[
        int,
        typer.Option(min=10, help="The change-point test's reference window, products."),
    ] = 200,
    master_every: Annotated[
        int,
        typer.Option(
            min=0,
            help="The watched station checks its master part every this many "
            "days, at the day's start (0: never).",
        ),
    ] = 1,
    station: StationOption = None,
    image_scale: ScaleOption = 0.5,
) -> None:
    """A simulated month through the real services and store: commissioning, products,
    a sensor swap recalibrated by the wizard's flow, a knocked sensor; each week graded by
    the CMM, the watched station beside the same month without the watch. The store is a
    temporary SQLite unless DATABASE_URL is set; progress goes to stderr."""
    from backend.cli.month import MonthPlan, format_month, run_month

    plan = MonthPlan(
        seed,
        days,
        per_day,
        swap_day=swap_day or None,
        knock_day=knock_day or None,
        knock_sensor=knock_sensor,
        reference_products=reference_products,
        master_every_days=master_every,
    )
    try:
        report = run_month(
            plan, _station(station, image_scale), lambda line: typer.echo(line, err=True)
        )
    except InputError as exc:
        typer.echo(json.dumps(exc.as_json()), err=True)
        raise typer.Exit(2) from exc
    typer.echo(json.dumps(report) if as_json else format_month(report))


def register(app: typer.Typer) -> None:
    """Add the ``sim`` group to ``app``."""
    app.add_typer(sim_app)
