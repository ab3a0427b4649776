"""A whole recalibration through the wizard on the simulated cell: the time of each step.

The paper's claim (section 3.2.2) is a recalibration by one technician in about five
minutes. Here the wizard's own callbacks (the ones its buttons call) drive the station's
REST API on a live 127.0.0.1 port, over the simulated paper cell: 10 sphere scans, the
hand-eye solve, 10 target captures (one move, two images each), the stationary previews,
then the activation (stores the captures, solves, activates 11 calibrations). No browser:
its rendering is not the station's time. Run at the cameras' full resolution (the default
cell, what ``make run`` serves) and at half (the browser test's cell).
"""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import uvicorn
import viser

from backend.api.main import create_app
from backend.services.cell import CellService
from backend.services.keys import create_key
from backend.settings import Settings
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.station.config import StationConfig, load_station
from db.migrate import upgrade
from db.session import transaction
from frontend.wizard.app import Wizard

SEED = 5


def _timed(results: dict[str, float], label: str, fn: Callable[[], None]) -> None:
    start = time.perf_counter()
    fn()
    results[label] = time.perf_counter() - start


def recalibrate(station: StationConfig, params: SimParams, directory: Path) -> dict[str, float]:
    """Seconds per step of one whole recalibration."""
    url = f"sqlite:///{directory / 'hvi.db'}"
    upgrade(url)
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    app.state.cell = CellService(SimDriver(station, SEED, params), "simulated", SimDriver)
    with transaction(app.state.sessionmaker) as session:
        key = create_key(session, "technician", name="bench")[1]
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="off")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    viewer = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    notes: list[tuple[str, str, str]] = []
    wizard = Wizard(
        viewer.gui, viewer.scene, lambda *n: notes.append(n), f"http://127.0.0.1:{port}", 3600
    )
    wizard.start.gui.key_in.value = key  # type: ignore[misc]
    times: dict[str, float] = {}
    try:
        wizard.start.connect()
        _timed(times, "scan plan", wizard.sphere_scans.propose_plan)
        _timed(times, "10 sphere scans", wizard.sphere_scans.scan_all)
        _timed(times, "hand-eye solve (stored)", wizard.sphere_scans.solve_hand_eye)
        wizard.go(3)
        wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
        _timed(times, "10 target captures (20 images)", wizard.target.capture_all)
        _timed(times, "stationary previews", wizard.target.solve_targets)
        wizard.go(4)
        _timed(
            times, "activation (store, solve, activate 11)", lambda: wizard.review.activate("bench")
        )
        assert wizard.state.step == 5 and len(wizard.state.activated) == 11, notes
        times["whole recalibration"] = sum(times.values())
    finally:
        wizard.close()
        viewer.stop()
        server.should_exit = True
        thread.join(timeout=10)
        app.state.engine.dispose()
    return times


def main() -> None:
    full = load_station()
    cases = [
        ("full resolution (1280x960)", full, SimParams()),
        (
            "half resolution, 4x supersampling",
            full.with_image_scale(0.5),
            SimParams(image_supersample=4),
        ),
    ]
    results = {}
    for name, station, params in cases:
        with tempfile.TemporaryDirectory() as directory:
            results[name] = recalibrate(station, params, Path(directory))
    steps = list(next(iter(results.values())))
    width = max(len(s) for s in steps)
    print(f"{'step':<{width}}  " + "  ".join(f"{name:>34}" for name in results))
    for step in steps:
        print(f"{step:<{width}}  " + "  ".join(f"{r[step]:>32.1f} s" for r in results.values()))
    print("paper (section 3.2.2): about 5 minutes for the whole recalibration, by hand")


if __name__ == "__main__":
    main()
