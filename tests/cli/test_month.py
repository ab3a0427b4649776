"""``hvi sim month`` (issue 15, part 3) on a reduced cell (the RPS sensors and the knocked
one, six flexible points, fifth-resolution cameras) and a short month, through the real
command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from sqlalchemy import create_engine, text
from typer.testing import CliRunner

from backend.cli import app
from backend.cli.month import Tape, format_month
from backend.sim.driver import SimDriver
from backend.station.config import StationConfig, load_station

FULL = load_station()
KNOCKED = "S07"
KEPT = {FULL.rps_point(role).sensor for role in "ABC"} | {KNOCKED}
#: Three days of 40 products, the swap on day 1, the knock half-way through day 2; the
#: change-point test's reference window 20 products (the station's 200 would need a
#: longer month).
SHORT = ["--days", "3", "--per-day", "40", "--swap-day", "1", "--knock-day", "2",
         "--reference-products", "20"]  # fmt: skip


#: Flexible points kept (each is a robot move of every product's simulation): every 8th,
#: spread over the part (the master check's seating needs points not on a line).
FLEXIBLE_EVERY = 8


def reduced() -> StationConfig:
    flexible = [p for p in FULL.points if p.sensor == "flex"][::FLEXIBLE_EVERY]
    return FULL.model_copy(
        update={
            "sensors": tuple(s for s in FULL.sensors if s.kind == "flexible" or s.name in KEPT),
            "points": tuple(p for p in FULL.points if p in flexible or p.sensor in KEPT),
        }
    )


@pytest.fixture(scope="module")
def station_yaml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("station") / "reduced.yaml"
    path.write_text(yaml.safe_dump(reduced().model_dump(mode="json"), sort_keys=False))
    return path


def _month(station_yaml: Path, *extra: str) -> list[str]:
    return ["sim", "month", "--seed", "3", "--json", "--station", str(station_yaml),
            "--image-scale", "0.2", *SHORT, *extra]  # fmt: skip


def _check_weeks(weeks: list[dict[str, object]], days: int, per_day: int) -> None:
    assert [w["week"] for w in weeks] == list(range(1, (days + 6) // 7 + 1))
    assert sum(int(w["products"]) for w in weeks) == days * per_day  # type: ignore[call-overload]
    for w in weeks:
        low, high = float(w["within_0_3_mm"]), float(w["within_0_5_mm"])  # type: ignore[arg-type]
        assert 0.0 <= low <= high <= 1.0


def test_a_short_month_reports_every_field(
    station_yaml: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DATABASE_URL", raising=False)
    result = CliRunner().invoke(app, _month(station_yaml))
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["vectors"] == 3 * len(reduced().points)
    assert report["store"] == "sqlite"
    _check_weeks(report["weeks"], 3, 40)
    _check_weeks(report["baseline_no_watch"]["weeks"], 3, 40)
    knocked = report["knocked"]
    assert set(knocked) == {"sensor", "day", "flagged_sensor", "flagged_day"}
    assert knocked["sensor"] == knocked["flagged_sensor"] == KNOCKED
    assert knocked["day"] == 2.5 and 2.5 <= knocked["flagged_day"] <= 3.5
    assert report["false_alarms"] == []
    (alarm,) = report["alarms"]
    assert alarm["explained_by"] == "knock" and alarm["sensor"] == KNOCKED
    swap = [e for e in report["events"] if e["day"] == 1]
    assert len(swap) == 1 and len(swap[0]["calibrations"]) == 1 + len(KEPT)
    assert {c["kind"] for c in swap[0]["calibrations"][1:]} == {"stationary"}
    # The watched station recalibrated the knocked sensor after its alarm; the baseline
    # did not, so its S07 point stays off for the rest of the day.
    answers = [e for e in report["events"] if "after its change point" in e["event"]]
    assert [e["event"].split()[0] for e in answers] == [KNOCKED]
    assert not any("change point" in e["event"] for e in report["baseline_no_watch"]["events"])
    assert [c["day"] for c in report["drift_checks"]] == [1.0, 2.0]
    assert all(c["scans"] == 10 and 0 < c["robot_s"] < 60 for c in report["drift_checks"])
    # the watched station's master part: its reference after commissioning, a check at the
    # start of each day from day 1, every stationary sensor's motion estimated; the
    # baseline runs none
    assert report["master_reference"]["loads"] == 5 and report["master_reference"]["robot_s"] > 0
    masters = report["master_checks"]
    assert [c["day"] for c in masters] == [1.0, 2.0]
    kept = sorted(KEPT)
    assert all(c["loads"] == 2 and sorted(c["shift_mm"]) == kept for c in masters)
    assert all(c["plausible"] and c["refused"] == [] for c in masters)
    assert all(c["flexible_residual_rms_mm"] < 0.15 for c in masters)
    assert not any("master" in e["event"] for e in report["baseline_no_watch"]["events"])
    text = format_month(report)
    assert "master checks: 2," in text
    assert f"knocked: {KNOCKED} on day 2.5; flagged: {KNOCKED}" in text
    assert "drift checks: 2," in text and "false alarms: 0" in text
    assert len([line for line in text.splitlines() if line.startswith("   1 ")]) == 1


def test_bad_options_are_refused_with_their_field(station_yaml: Path) -> None:
    runner = CliRunner()
    for argv, needle in (
        (["sim", "month", "--seed", "-1"], "--seed"),
        (["sim", "month", "--days", "0"], "--days"),
        (["sim", "month", "--per-day", "0"], "--per-day"),
        (["sim", "month", "--reference-products", "5"], "--reference-products"),
    ):
        result = runner.invoke(app, argv)
        assert result.exit_code == 2 and needle in result.output, result.output
        assert "Traceback" not in result.output
    for extra, field in (
        (["--knock-day", "3"], "knock_day"),
        (["--swap-day", "7"], "swap_day"),
        (["--knock-sensor", "S99"], "knock_sensor"),
        (["--knock-sensor", "flex"], "knock_sensor"),
    ):
        result = runner.invoke(app, _month(station_yaml, *extra))
        assert result.exit_code == 2, result.output
        assert json.loads(result.stderr.strip().splitlines()[-1])["field"] == field


def test_a_given_store_is_used_and_never_written_twice(
    station_yaml: Path, migrated_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DATABASE_URL", migrated_url)
    argv = _month(station_yaml, "--days", "1", "--per-day", "2", "--swap-day", "0",
                  "--knock-day", "0")  # fmt: skip
    runner = CliRunner()
    first = runner.invoke(app, argv)
    assert first.exit_code == 0, first.output
    report = json.loads(first.stdout)
    assert report["store"] == migrated_url.split(":", 1)[0]
    assert report["knocked"]["sensor"] is None and report["swap"]["day"] is None
    engine = create_engine(migrated_url)
    with engine.connect() as connection:
        rows = connection.execute(
            text(
                "SELECT s.name, count(p.id) FROM stations s JOIN products p "
                "ON p.station_id = s.id GROUP BY s.name ORDER BY s.name"
            )
        ).all()
    engine.dispose()
    assert [tuple(r) for r in rows] == [("month-3-baseline", 2), ("month-3-watch", 2)]
    again = runner.invoke(app, argv)
    assert again.exit_code == 2
    assert json.loads(again.stderr.strip().splitlines()[-1])["field"] == "DATABASE_URL"


def test_the_tape_replays_the_cells_answers_in_order() -> None:
    station = reduced().with_image_scale(0.2)
    driver = SimDriver(station, 1)
    tape = Tape(driver, station.model_copy(update={"name": "renamed"}))
    pose = station.stationary_sensors[0].calibration_pose()
    assert tape.station.name == "renamed"
    with tape.recording() as answers:
        tape.move_to_pose(pose)
        recorded = (tape.read_flange_pose(), tape.capture_image("flex"))
    assert [name for name, _ in answers] == ["move_to_pose", "read_flange_pose", "capture_image"]
    replay = Tape(SimDriver(station, 2), station)
    with replay.replaying(answers):
        replay.move_to_pose(pose)
        np.testing.assert_array_equal(replay.read_flange_pose(), recorded[0])
        np.testing.assert_array_equal(replay.capture_image("flex"), recorded[1])
    with (
        pytest.raises(AssertionError, match="replay asked for capture_image"),
        replay.replaying(answers),
    ):
        replay.capture_image("flex")
    with (
        pytest.raises(AssertionError, match="2 recorded answers were not asked for"),
        replay.replaying(answers),
    ):
        replay.move_to_pose(pose)
    # Outside a recording or a replay, calls reach the cell.
    replay.move_to_pose(pose)
    assert replay.read_flange_pose().shape == (4, 4)
