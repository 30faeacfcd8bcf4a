"""The simulated technician (`ols sim wizards`): the real rectification and stationing
wizards run on two stations of default_field_errors.toml (heading 10 mrad, level 5 mrad,
roll 1°, azimuth and elevation offsets 5 mrad off); the saved file is read back as TOML
and its values checked against the scenario's truth, its 1-sigmas for presence.
Bad input (unknown station, unusable --out) is refused before anything is written."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from ols_app import cli
from ols_app.config.deployment import load_deployment
from ols_app.commands.simwizards import pointing_errors, run_technician, survey_masts, usable_masts
from ols_app.errors import ConfigError
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO_PATH = ROOT / "resources" / "scenarios" / "default_field_errors.toml"
SCENARIO = load_scenario(SCENARIO_PATH)
RUN = ("O", "T2")  # the overview (with its zoom lens) and a tracking station


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.fixture(scope="module")
def technician(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("technician")
    out = tmp / "corrected.toml"
    result = run_technician(SCENARIO_PATH, out, stations=",".join(RUN), seed=3, screenshots=tmp / "shots",
                            verbose=False)
    return out, result


def file_station(data: dict, sid: str) -> dict:
    return next(st for st in data["stations"] if st["id"] == sid)


def test_saved_values_match_the_truth_and_carry_sigmas(technician):
    out, result = technician
    data = tomllib.loads(out.read_text(encoding="utf-8"))
    configured = tomllib.loads(SCENARIO.deployment.path.read_text(encoding="utf-8"))
    for sid in RUN:
        entry, true = file_station(data, sid), SCENARIO.true_geometry(sid)
        # The file's own units, against the truth (configured + injected errors).
        heading = math.radians(entry["heading_deg"])
        pitch, roll = math.radians(entry["level"]["pitch_deg"]), math.radians(entry["level"]["roll_deg"])
        rect = entry["rectification"]
        assert abs(wrap(SCENARIO.configured_geometry(sid).heading - true.heading)) > 9e-3  # the error to find
        # Within 0.3 mrad only when the stationing built on the rectified offsets (the 5 mrad
        # azimuth offset would move the heading by ~4 mrad).
        assert abs(wrap(heading - true.heading)) < 0.3e-3, (sid, heading - true.heading)
        assert abs(pitch - true.level_pitch) < 0.1e-3 and abs(roll - true.level_roll) < 0.1e-3, sid
        assert abs(math.radians(rect["roll_offset_deg"]) - true.roll_offset) < math.radians(0.1), sid
        assert abs(rect["azimuth_offset_mrad"] * 1e-3 - true.azimuth_offset) < 0.2e-3, sid
        assert abs(math.radians(rect["elevation_offset_deg"]) - true.elevation_offset) < 0.5e-3, sid
        level = entry["level"]
        for sigma in (entry["heading_sigma_mrad"], level["pitch_sigma_mrad"], level["roll_sigma_mrad"],
                      rect["roll_offset_sigma_mrad"], rect["azimuth_offset_sigma_mrad"],
                      rect["elevation_offset_sigma_mrad"]):
            assert 0 < sigma < 1.0, (sid, entry)
        # Surveyed positions are held, not adjusted.
        assert entry["position"] == file_station(configured, sid)["position"]
        # The bearing the back end gets at the drone: tens of mrad off before, a fraction after.
        assert result["stations"][sid]["values"]["heading"] == pytest.approx(heading, abs=1e-9)
        assert result["stations"][sid]["pointing_rms_before"] > 5e-3
        assert result["stations"][sid]["pointing_rms"] < 0.4e-3, sid
    saved = load_deployment(out)
    for sid in ("T1", "T3"):  # not run: as configured, no sigmas
        g, c = saved.station(sid).geometry, SCENARIO.configured_geometry(sid)
        for name in ("heading", "level_pitch", "level_roll", "roll_offset", "azimuth_offset", "elevation_offset"):
            assert getattr(g, name) == pytest.approx(getattr(c, name), abs=1e-12), (sid, name)
        assert "heading_sigma_mrad" not in file_station(data, sid)
        assert "azimuth_offset_sigma_mrad" not in file_station(data, sid)["rectification"]


def test_the_masts_used_are_in_the_file_and_were_each_sighted_twice(technician):
    out, result = technician
    data = tomllib.loads(out.read_text(encoding="utf-8"))
    names = [lm["name"] for lm in data["landmarks"]]
    assert all(lm.name in names for lm in SCENARIO.deployment.landmarks)  # the file's own ones are kept
    frame = SCENARIO.deployment.frame
    for name, enu in survey_masts(SCENARIO.deployment).items():
        lm = next(x for x in data["landmarks"] if x["name"] == name)
        assert np.allclose(frame.to_enu(lm["lat"], lm["lon"], lm["alt"]), enu, atol=1e-3)
    truth_eyes = {sid: SCENARIO.true_geometry(sid).position for sid in RUN}
    for sid in RUN:
        st = result["stations"][sid]
        assert len(st["landmarks"]) >= 3 and st["sightings"] == 2 * len(st["landmarks"])
        for name in st["landmarks"]:
            lm = next(x for x in data["landmarks"] if x["name"] == name)
            dist = np.linalg.norm(frame.to_enu(lm["lat"], lm["lon"], lm["alt"]) - truth_eyes[sid])
            assert 1000.0 <= dist <= 3000.0


def test_every_step_has_a_screenshot(technician):
    out, _result = technician
    for sid in RUN:
        for step in ("rectification_level", "rectification_roll", "rectification_azimuth", "rectification_elevation",
                     "stationing_level", "stationing_landmarks"):
            image = cv2.imread(str(out.parent / "shots" / f"{sid}_{step}.png"))
            assert image is not None and image.shape[0] > 400 and image.shape[1] > 800, (sid, step)


def test_pointing_error_of_the_truth_is_zero_and_of_the_configured_geometry_large():
    for sid in ("T1", "T3"):
        exact = pointing_errors(SCENARIO, sid, SCENARIO.true_geometry(sid))
        assert exact.size > 10 and float(np.max(exact)) < 1e-9
        # 10 mrad of heading alone turns every bearing about the vertical: a target at
        # elevation e (the drone flies 5-25° up) is missed by 10 mrad x cos e.
        true = SCENARIO.true_geometry(sid)
        off = pointing_errors(SCENARIO, sid, true.replace(heading=true.heading + 10e-3))
        assert off.size == exact.size
        assert np.all(off > 10e-3 * math.cos(math.radians(30))) and np.all(off < 10e-3 * (1 + 1e-6))


def test_masts_behind_the_unit_below_the_skyline_or_too_near_are_left_out():
    t1 = SCENARIO.true_geometry("T1")  # faces south: its blind sector (pan beyond ±159°) looks north

    def at(pan_deg: float, dist: float, up: float) -> np.ndarray:
        az = t1.heading + math.radians(pan_deg)
        return t1.position + np.array([dist * math.sin(az), dist * math.cos(az), up])

    masts = {
        "behind": at(180.0, 2000.0, 60.0),
        "edge": at(157.5, 2000.0, 60.0),  # within reach, but 1.5° from the cable stop
        "low": at(-60.0, 2000.0, 1.0),  # 0.03° up; the skyline stands 0.3-0.6° high
        "near": at(30.0, 400.0, 30.0),
        "fine": at(-30.0, 1900.0, 60.0),
    }
    used, left = usable_masts(SCENARIO, "T1", masts)
    assert used == ["fine"], left
    assert "pan_limits" in left["behind"] and "blind sector" in left["edge"]
    assert "skyline" in left["low"] and "km away" in left["near"]


def test_bad_input_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "out.toml"
    with pytest.raises(ConfigError, match=r"stations: no station 'T9'.*stations are: O, T1, T2, T3"):
        run_technician(SCENARIO_PATH, out, stations=["O", "T9"], verbose=False)
    with pytest.raises(ConfigError, match="given more than once"):
        run_technician(SCENARIO_PATH, out, stations="O,O", verbose=False)
    with pytest.raises(ConfigError, match="out: .*does not exist or is not a directory"):
        run_technician(SCENARIO_PATH, tmp_path / "missing" / "out.toml", verbose=False)
    with pytest.raises(ConfigError, match="is a directory"):
        run_technician(SCENARIO_PATH, tmp_path, verbose=False)
    with pytest.raises(ConfigError, match="the scenario's own deployment file"):
        run_technician(SCENARIO_PATH, SCENARIO.deployment.path, verbose=False)
    with pytest.raises(ConfigError, match="seed"):
        run_technician(SCENARIO_PATH, out, seed=-1, verbose=False)
    assert not out.exists()
    # The command line says what was wrong, exit status 1.
    rc = cli.main(["sim", "wizards", "--scenario", str(SCENARIO_PATH), "--out", str(out), "--stations", "O,X"])
    err = capsys.readouterr().err
    assert rc == 1 and "no station 'X'" in err and "stations are: O, T1, T2, T3" in err
    assert not out.exists()
