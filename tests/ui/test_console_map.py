"""The map: tracks and ellipses at the right map coordinates, fields of view, rays, and
the coordinates under the cursor against the deployment's own surveyed positions."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Transformer
from PySide6 import QtCore
from qt_helpers import send_mouse

from ols_app.ui.map_items import covariance_ellipse, fov_wedge, nice_length


def test_track_marker_and_ellipses_are_where_the_track_is(window, overview):
    track = overview.snapshot().tracks[0]
    items = window.map.tracks[track.id]
    x, y = items.marker.getData()
    assert (x[0], y[0]) == pytest.approx(tuple(track.position_enu[:2]))
    h_inv = np.linalg.inv(np.asarray(track.covariance)[:2, :2])
    for k, curve in zip((1.0, 2.0), items.ellipses):
        ex, ey = curve.getData()
        d = np.column_stack([ex, ey]) - track.position_enu[:2]
        # Every point of the k-sigma ellipse has Mahalanobis distance k from the track.
        assert np.allclose(np.einsum("ij,jk,ik->i", d, h_inv, d), k * k, rtol=1e-9)
    hx, hy = items.history.getData()
    assert np.allclose(hx, track.history[:, 1]) and np.allclose(hy, track.history[:, 2])


def test_ellipse_of_a_known_covariance():
    # Axes 30 m east-west and 10 m north-south, rotated by 30 degrees: the ellipse's
    # extreme points lie along the rotated axes at those distances.
    a, b, phi = 30.0, 10.0, math.radians(30.0)
    r = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    cov = r @ np.diag([a * a, b * b]) @ r.T
    pts = covariance_ellipse((100.0, -50.0), cov, k=2.0, n=3600) - (100.0, -50.0)
    dist = np.hypot(pts[:, 0], pts[:, 1])
    assert dist.max() == pytest.approx(2 * a, rel=1e-5) and dist.min() == pytest.approx(2 * b, rel=1e-5)
    far = pts[np.argmax(dist)]
    axis_angle = math.atan2(far[1], far[0]) % math.pi  # the major axis, either end
    assert axis_angle == pytest.approx(phi, abs=1e-3)


def test_field_of_view_wedge_points_along_the_camera(window, overview, deployment):
    view = overview.snapshot().stations["T2"]
    wedge = window.map.wedges["T2"]
    pts = np.array([[p.x(), p.y()] for p in wedge.polygon()])
    assert pts[0] == pytest.approx(view.position_enu[:2])
    arc = pts[1:] - pts[0]
    bearings = np.arctan2(arc[:, 0], arc[:, 1])  # clockwise from north
    cam = deployment.station("T2").camera
    hfov = 2 * math.atan((cam.width / 2) / cam.fx)  # pinhole, principal point centred
    width = (bearings[-1] - bearings[0]) % (2 * math.pi)
    assert width == pytest.approx(hfov, rel=1e-6)
    centre = math.atan2(arc[len(arc) // 2, 0], arc[len(arc) // 2, 1]) % (2 * math.pi)
    assert centre == pytest.approx(view.status.az % (2 * math.pi), abs=1e-9)


def test_bearing_rays_start_at_the_station_and_point_along_the_bearing(window, overview):
    for ray in overview.snapshot().rays:
        x, y = window.map.rays[ray.station].getData()
        assert (x[0], y[0]) == pytest.approx(tuple(ray.origin[:2]))
        v = np.array([x[1] - x[0], y[1] - y[0]])
        d = ray.direction[:2] / np.linalg.norm(ray.direction[:2])
        assert np.allclose(v / np.linalg.norm(v), d)


def test_cursor_over_a_station_reads_its_surveyed_coordinates(window, deployment):
    t1 = deployment.station("T1")
    vb = window.map.viewbox
    scene = vb.mapViewToScene(QtCore.QPointF(float(t1.geometry.position[0]), float(t1.geometry.position[1])))
    viewport = window.map.plot_widget.viewport()
    pos = window.map.plot_widget.mapFromScene(scene)
    send_mouse(viewport, QtCore.QEvent.Type.MouseMove, pos, QtCore.Qt.MouseButton.NoButton,
               QtCore.Qt.MouseButton.NoButton)
    text = window.map.cursor_label.text()
    # Within a screen pixel of T1 (a few metres), the file's lat/lon of T1.
    metres_per_px = (vb.viewRange()[0][1] - vb.viewRange()[0][0]) / vb.width()
    tol_deg = 2 * metres_per_px / 111_000.0 / math.cos(math.radians(t1.lat))
    lat = float(text.split("WGS84 ")[1].split(" N")[0])
    lon = float(text.split(", ")[1].split(" E")[0])
    assert abs(lat - t1.lat) < tol_deg and abs(lon - t1.lon) < tol_deg
    # UTM zone 33 (16.65 E) from PROJ directly, at the exact station position.
    exact = window.map.coordinates_text(float(t1.geometry.position[0]), float(t1.geometry.position[1]))
    e, n = Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True).transform(t1.lon, t1.lat)
    assert f"33U {e:.0f} E {n:.0f} N" in exact
    assert "MGRS 33U" in exact


def test_landmarks_and_decorations(window, deployment):
    xs, ys = window.map.landmarks.getData()
    assert len(xs) == len(deployment.landmarks)
    assert np.allclose(xs, [lm.enu[0] for lm in deployment.landmarks])
    assert window.map.north.isVisible() and window.map.scale_bar.isVisible()
    (x0, x1), _ = window.map.viewbox.viewRange()
    assert window.map.scale_bar.size <= 0.2 * (x1 - x0) < 2.5 * window.map.scale_bar.size


def test_down_station_is_greyed_and_labelled(window, overview, deployment):
    from conftest import make_snapshot

    overview.set_snapshot(make_snapshot(deployment, down=("T3",)))
    window.refresh_all()
    assert window.map.station_labels["T3"].toPlainText() == "T3 (down)"
    assert not window.map.wedges["T3"].isVisible()


@pytest.mark.parametrize("target, expected", [(1234.0, 1000.0), (0.3, 0.2), (75.0, 50.0), (5.0, 5.0)])
def test_nice_scale_bar_lengths(target, expected):
    assert nice_length(target) == pytest.approx(expected)


def test_wedge_geometry_function():
    poly = fov_wedge((10.0, 20.0), math.radians(90.0), math.radians(20.0), 100.0, n=2)
    assert poly[0] == pytest.approx((10.0, 20.0))
    assert poly[2] == pytest.approx((110.0, 20.0))  # centre of the arc: due east
