"""The ``hvi`` command line (typer). Each command group lives in its own module."""

from __future__ import annotations

import typer

from backend.cli import keys, line, sim, solve, station, wizard

app = typer.Typer(
    name="hvi",
    help="Hybrid visual inspection station: calibrate, inspect, correlate with the CMM.",
    no_args_is_help=True,
    add_completion=False,
)
station.register(app)
keys.register(app)
solve.register(app)
sim.register(app)
line.register(sim.sim_app)
wizard.register(app)
