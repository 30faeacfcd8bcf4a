import math

import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.geodesy import enu_to_aer
from ols_app.engine.handoff import cue_direction, rank_stations, segment_blocked
from ols_app.engine.kinematics import UnitGeometry, aim, camera_pose
from ols_app.engine.triangulation import cramer_rao
from ols_app.sim.scenario import Building
from ols_app.sim.truth import segment_hits_box

CAM = CameraModel.from_datasheet(1280, 960, 3.75e-6, 0.050)
TARGET = np.array([0.0, 1000.0, 300.0])
SIGMA = 0.5 * CAM.angle_per_pixel


def unit(position, **kw) -> UnitGeometry:
    return UnitGeometry(position=np.asarray(position, float), heading=0.0, **kw)


def layout():
    return {
        "A": (unit([0.0, 0.0, 0.0]), CAM),
        "B": (unit([1000.0, 1000.0, 0.0]), CAM),  # looks across A's line of sight
        "C": (unit([300.0, 0.0, 0.0]), CAM),  # almost beside A: a narrow convergence
        # its tilt joint stops at 5.7 deg: the target at ~17 deg is out of reach
        "D": (unit([-1000.0, 1000.0, 0.0], tilt_limits=(-0.2, 0.1)), CAM),
    }


def crb_sigma(ids, stations):
    origins = np.array([stations[i][0].position for i in ids])
    return math.sqrt(np.trace(cramer_rao(TARGET, origins, np.full(len(ids), SIGMA))))


def test_best_convergence_ranks_first_and_unreachable_is_refused():
    stations = layout()
    ranked = rank_stations(TARGET, [0, 0, 0], stations, {"A"})
    ids = [r.station for r in ranked]
    assert ids[:2] == ["B", "C"]
    assert ranked[0].score > ranked[1].score > 0
    # the score is the inverse of the Cramer-Rao 3-D sigma with the station added
    assert ranked[0].score == pytest.approx(1 / crb_sigma(["A", "B"], stations), rel=1e-3)
    assert ranked[1].score == pytest.approx(1 / crb_sigma(["A", "C"], stations), rel=1e-3)
    assert ranked[0].reason.startswith("convergence") and "range 1.04 km" in ranked[0].reason
    d = ranked[-1]
    assert d.station == "D" and d.score == 0.0
    assert d.reason.startswith("unreachable") and "tilt" in d.reason
    assert "A" not in ids  # already seeing: not ranked


def test_convergence_reported_matches_the_geometry():
    stations = layout()
    ranked = {r.station: r for r in rank_stations(TARGET, [0, 0, 0], stations, {"A"})}
    for sid in ("B", "C"):
        u = TARGET - stations[sid][0].position
        w = TARGET - stations["A"][0].position
        angle = math.degrees(math.acos(u @ w / np.linalg.norm(u) / np.linalg.norm(w)))
        assert f"convergence {angle:.0f}° with A" in ranked[sid].reason


def test_an_occluded_station_is_refused():
    stations = layout()
    # a tall block on B's line of sight
    mid = 0.5 * (stations["B"][0].position + TARGET)
    tower = Building("water tower", np.array([mid[0], mid[1], 0.0]), 40.0, 40.0, 400.0, 0.4)
    ranked = {r.station: r for r in rank_stations(TARGET, [0, 0, 0], stations, {"A"}, [tower])}
    assert ranked["B"].score == 0.0 and ranked["B"].reason == "occluded by water tower"
    assert ranked["C"].score > 0
    # a callable occluder may name what blocks
    ranked = {r.station: r for r in rank_stations(
        TARGET, [0, 0, 0], stations, {"A"}, lambda o, p: "hill" if o[0] > 500 else False)}
    assert ranked["B"].reason == "occluded by hill" and ranked["C"].score > 0


def test_segment_test_agrees_with_the_simulators_line_of_sight():
    rng = np.random.default_rng(3)
    box = Building("hall", np.array([10.0, -20.0, -5.0]), 60.0, 25.0, 30.0, 0.7)
    p0 = rng.uniform(-80, 80, size=(400, 3))
    p1 = rng.uniform(-80, 80, size=(400, 3))
    expected = segment_hits_box(p0, p1, box)
    got = np.array([segment_blocked(a, b, box) for a, b in zip(p0, p1)])
    assert np.array_equal(got, expected) and 20 < expected.sum() < 380


def test_range_and_field_of_view():
    stations = layout()
    ranked = {r.station: r for r in rank_stations(TARGET, [0, 0, 0], stations, {"A"}, max_range=1050.0)}
    assert ranked["C"].reason.startswith("out of range") and ranked["C"].score == 0.0
    assert ranked["B"].score > 0
    # a vague cue (100 m across at 1 km: wider than the 4.8 deg half field of view) costs score
    sharp = {r.station: r for r in rank_stations(TARGET, [0, 0, 0], stations, {"A"}, covariance=np.eye(3))}
    vague = {r.station: r for r in rank_stations(TARGET, [0, 0, 0], stations, {"A"},
                                                 covariance=np.eye(3) * 100.0**2)}
    assert "field of view" in vague["B"].reason and "field of view" not in sharp["B"].reason
    assert vague["B"].score < 0.7 * (1 / crb_sigma(["A", "B"], stations))


def test_lead_time_moves_the_aim_point():
    stations = layout()
    v = np.array([0.0, 0.0, 60.0])  # climbing fast: in 5 s it is 300 m higher
    ranked = {r.station: r for r in rank_stations(TARGET, v, stations, {"A"}, lead_s=5.0)}
    assert ranked["D"].score == 0.0
    az, el = cue_direction(stations["B"][0], TARGET, v, 5.0)
    expected = enu_to_aer(TARGET + 5.0 * v - stations["B"][0].position)
    assert az == pytest.approx(float(expected[0]), abs=1e-12) and el == pytest.approx(float(expected[1]), abs=1e-12)


def test_cue_direction_is_the_optical_axis_when_aimed_with_link_offsets():
    geom = UnitGeometry(position=np.array([50.0, -20.0, 2.0]), heading=0.3,
                        link_ground_azi=np.array([0.0, 0.0, 0.4]), link_azi_ele=np.array([0.08, 0.0, 0.12]),
                        link_ele_cam=np.array([0.1, 0.06, 0.0]), link_cam_focus=np.array([0.05, 0.0, 0.0]))
    point = np.array([-300.0, 150.0, 80.0])
    az, el = cue_direction(geom, point, [0, 0, 0], camera=CAM)
    sol = aim(geom, CAM, point=point)
    axis = camera_pose(geom, sol.pan, sol.tilt)[:3, 0]
    a_az, a_el, _ = enu_to_aer(axis)
    assert az == pytest.approx(float(a_az), abs=1e-9) and el == pytest.approx(float(a_el), abs=1e-9)
    # the link offsets matter: from the ground joint the direction differs
    n_az, n_el, _ = enu_to_aer(point - geom.position)
    assert math.hypot(az - float(n_az), el - float(n_el)) > 1e-4
    # without a camera model the principal ray stands in: the same answer
    assert cue_direction(geom, point, [0, 0, 0]) == pytest.approx((az, el), abs=1e-9)


def test_no_station_seeing_yet_still_ranks_by_range():
    stations = {sid: stations for sid, stations in layout().items() if sid != "D"}
    ranked = rank_stations(TARGET, [0, 0, 0], stations, set())
    assert len(ranked) == 3 and all(r.score > 0 for r in ranked)
    assert ranked[0].station == "A"  # the closest


def test_bad_input_is_refused_by_name():
    stations = layout()
    with pytest.raises(GeometryError, match="seeing"):
        rank_stations(TARGET, [0, 0, 0], stations, 5)
    with pytest.raises(GeometryError, match="target_enu"):
        rank_stations([0, math.nan, 0], [0, 0, 0], stations, {"A"})
    with pytest.raises(GeometryError, match=r"stations\['X'\]"):
        rank_stations(TARGET, [0, 0, 0], {"X": (1, 2)}, set())
    with pytest.raises(GeometryError, match="occluders"):
        rank_stations(TARGET, [0, 0, 0], stations, {"A"}, [42])
    with pytest.raises(GeometryError, match="geometry"):
        cue_direction("A", TARGET, [0, 0, 0])
    with pytest.raises(GeometryError, match="covariance"):
        rank_stations(TARGET, [0, 0, 0], stations, {"A"}, covariance=np.eye(2))


def test_seeing_stations_without_geometry_are_named_in_the_reasons():
    stations = layout()
    only_candidates = {sid: stations[sid] for sid in ("B", "C")}
    ranked = rank_stations(TARGET, [0, 0, 0], only_candidates, {"A"})
    assert [r.station for r in ranked] == ["B", "C"]  # by range alone: B is the nearer
    assert all("convergence not judged (no geometry for A)" in r.reason for r in ranked)
