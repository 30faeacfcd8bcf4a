"""Stream tiles: the frame on screen pixel for pixel, DOWN instead of a frozen picture,
click to control, drag a box -> the right sensor-pixel box to overview.select."""
from __future__ import annotations

import dataclasses
import math
from datetime import datetime, timezone

import numpy as np
import pytest
from conftest import PREVIEW_H, PREVIEW_W, make_snapshot
from console_standin import T0, block_image
from PySide6 import QtCore
from qt_helpers import click, drag, grab_array, item_to_widget

from ols_app.ui import style
from ols_app.ui.stream_tile import preview_rect_to_sensor_box, sensor_box_to_preview

BLOCKS = 4


def block_centres(width: int, height: int, blocks: int = BLOCKS):
    """(row, col) of the centre pixel of every block of `block_image`."""
    for i in range(blocks):
        for j in range(blocks):
            yield int((i + 0.5) * height / blocks), int((j + 0.5) * width / blocks)


def shown_levels(tile) -> tuple[np.ndarray, np.ndarray]:
    """Grey levels on screen at every block centre, and the image's own levels there."""
    shot = grab_array(tile.view)
    image = tile_image(tile)
    overlays = [item.sceneBoundingRect() for item in (tile.box_item, tile.box_text, tile.crosshair, tile.detections)
                if item.isVisible()]
    got, want = [], []
    for r, c in block_centres(image.shape[1], image.shape[0]):
        scene = tile.viewbox.mapViewToScene(QtCore.QPointF(c + 0.5, r + 0.5))  # pixel (r, c) spans [c, c+1)
        if any(rect.adjusted(-3, -3, 3, 3).contains(scene) for rect in overlays):
            continue  # a label or box is drawn over this block
        p = tile.view.mapFromScene(scene)
        got.append(shot[p.y(), p.x()])
        want.append(image[r, c])
    return np.array(got), np.array(want)


def tile_image(tile):
    return tile._test_image


def test_every_tile_shows_its_frame(window, overview):
    snap = overview.snapshot()
    assert set(window.streams.tiles) == set(snap.stations)
    for sid, tile in window.streams.tiles.items():
        tile._test_image = snap.stations[sid].image
        got, want = shown_levels(tile)
        assert len(got) >= BLOCKS * BLOCKS - 2
        # Grey image: R = G = B = the image's level (8-bit, levels fixed 0..255).
        assert np.all(np.abs(got.astype(int) - want[:, None].astype(int)) <= 2), (sid, got[:, 0], want)


def test_a_new_frame_replaces_the_old(window, overview, deployment):
    snap = make_snapshot(deployment)
    tile = window.streams.tiles["T2"]
    view = snap.stations["T2"]
    fresh = block_image(PREVIEW_W, PREVIEW_H, seed=99)
    preview = dataclasses.replace(view.preview, frame_id=view.preview.frame_id + 1, t=T0 + 0.04)
    snap.stations["T2"] = dataclasses.replace(view, image=fresh, preview=preview)
    overview.set_snapshot(snap)
    window.refresh_all()
    tile._test_image = fresh
    got, want = shown_levels(tile)
    assert np.all(np.abs(got[:, 0].astype(int) - want.astype(int)) <= 2)


def test_bgr_frames_are_shown_in_their_colours(window, overview, deployment):
    snap = make_snapshot(deployment)
    bgr = np.zeros((PREVIEW_H, PREVIEW_W, 3), np.uint8)
    bgr[:, : PREVIEW_W // 2] = (255, 0, 0)  # OpenCV order: blue on the left
    bgr[:, PREVIEW_W // 2:] = (0, 0, 255)  # red on the right
    view = snap.stations["T3"]
    snap.stations["T3"] = dataclasses.replace(view, image=bgr, preview=dataclasses.replace(view.preview, frame_id=7))
    overview.set_snapshot(snap)
    window.refresh_all()
    tile = window.streams.tiles["T3"]
    shot = grab_array(tile.view)
    left = item_to_widget(tile, PREVIEW_W * 0.25, PREVIEW_H * 0.2)
    right = item_to_widget(tile, PREVIEW_W * 0.75, PREVIEW_H * 0.2)
    assert tuple(shot[left.y(), left.x()]) == (0, 0, 255)  # RGB on screen
    assert tuple(shot[right.y(), right.x()]) == (255, 0, 0)


def test_lost_station_shows_down_not_a_frozen_picture(window, overview, deployment):
    tile = window.streams.tiles["T3"]
    assert not tile.is_down
    overview.set_snapshot(make_snapshot(deployment, down=("T3",), never=("T2",)))
    window.refresh_all()
    assert tile.is_down and tile.pages.currentWidget() is tile.down_label
    since = datetime.fromtimestamp(T0 - 124.0, tz=timezone.utc).strftime("%H:%M:%S")  # down_since
    assert "STATION T3 DOWN" in tile.down_label.text()
    assert f"since {since} UTC" in tile.down_label.text()
    assert "2 min 04 s ago" in tile.down_label.text()
    never = window.streams.tiles["T2"]
    assert never.is_down and "never heard" in never.down_label.text()
    # In pixels: the page is the grey of the DOWN overlay with red text; no other grey
    # (the old picture was grey blocks) is left on it.
    shot = grab_array(tile.pages)
    grey = np.all(shot == np.array(style.DOWN_GREY, np.uint8), axis=-1)
    assert grey.mean() > 0.7
    neutral = (shot[..., 0] == shot[..., 1]) & (shot[..., 1] == shot[..., 2])
    assert np.array_equal(neutral, grey)
    assert np.all(shot[~grey][:, 0] > shot[~grey][:, 1])  # text: red over grey
    # The status bar counts the links.
    assert window.status.links.text() == "links 2/4 up"


def test_station_coming_back_shows_live_frames(window, overview, deployment):
    overview.set_snapshot(make_snapshot(deployment, down=("T1",)))
    window.refresh_all()
    tile = window.streams.tiles["T1"]
    assert tile.is_down
    overview.set_snapshot(make_snapshot(deployment))
    window.refresh_all()
    assert not tile.is_down and tile.pages.currentWidget() is tile.view
    tile._test_image = overview.snapshot().stations["T1"].image
    got, want = shown_levels(tile)
    assert np.all(np.abs(got[:, 0].astype(int) - want.astype(int)) <= 2)


def test_click_on_a_tile_makes_it_the_controlled_station(window, qtbot):
    assert window.controlled == "O"
    tile = window.streams.tiles["T2"]
    click(tile.view.viewport(), tile.view.viewport().rect().center())
    assert window.controlled == "T2"
    assert window.station_panel.station_id == "T2" and window.control.station == "T2"
    assert tile.controlled and not window.streams.tiles["O"].controlled
    assert style.CONTROLLED_BORDER.lower() in tile.styleSheet().lower()


def test_overlay_box_is_drawn_where_the_station_says(window, deployment):
    tile = window.streams.tiles["T1"]
    scale = PREVIEW_W / deployment.station("T1").camera.width
    rect = tile.box_item.rect()
    assert tile.box_item.isVisible()
    # make_snapshot gives T1 the sensor box [600, 400, 80, 60].
    assert (rect.x(), rect.y(), rect.width(), rect.height()) == pytest.approx(
        (600 * scale, 400 * scale, 80 * scale, 60 * scale))
    assert "#3" in tile.box_text.toPlainText()


def test_drag_selects_the_sensor_pixel_box(window, overview, deployment, qtbot):
    tile = window.streams.tiles["T2"]
    camera = deployment.station("T2").camera
    scale = PREVIEW_W / camera.width  # 0.25: 4 sensor px per preview px
    x0, y0, x1, y1 = 40.0, 30.0, 100.0, 70.0  # preview edge coordinates
    start, end = item_to_widget(tile, x0, y0), item_to_widget(tile, x1, y1)
    zoom = (end.x() - start.x()) / (x1 - x0)  # widget px per preview px
    assert zoom > 0.5
    emitted = []
    tile.box_selected.connect(lambda *args: emitted.append(args))
    with qtbot.waitSignal(window.selection_done, timeout=3000):
        drag(tile.view.viewport(), start, end)
    [(station, box, frame_id)] = emitted
    expected = (x0 / scale, y0 / scale, (x1 - x0) / scale, (y1 - y0) / scale)  # (160, 120, 240, 160)
    tol = 1.0 / (zoom * scale) + 1.0  # a widget pixel of quantisation, in sensor px
    assert station == "T2"
    assert all(isinstance(v, int) for v in box)
    assert np.allclose(box, expected, atol=tol), (box, expected)
    assert frame_id == overview.snapshot().stations["T2"].preview.frame_id
    # The window passed it to the back end, logged the target, and the rubber band is gone.
    assert overview.calls_of("select") == [("T2", tuple(box), frame_id)]
    assert "tracking target tgt-1" in window.status.currentMessage()
    assert not tile.viewbox.band.isVisible()


def test_a_tiny_drag_is_not_a_selection(window, overview, qtbot):
    tile = window.streams.tiles["O"]
    start = item_to_widget(tile, 50.0, 50.0)
    drag(tile.view.viewport(), start, start + QtCore.QPoint(0, 30))  # zero width
    assert overview.calls_of("select") == []


def test_box_conversion_round_trip_and_clipping():
    scale = 0.3125  # 400 px preview of a 1280 px sensor
    for box in [(0, 0, 1280, 960), (17, 923, 5, 37), (640, 480, 1, 1)]:
        x, y, w, h = sensor_box_to_preview(box, scale)
        assert preview_rect_to_sensor_box(x, y, x + w, y + h, scale, 1280, 960) == box
    # Dragged past the image edges, from bottom-right to top-left: clipped, normalised.
    assert preview_rect_to_sensor_box(450.0, 310.0, -20.0, 290.0, scale, 1280, 960) == (0, 928, 1280, 32)
    with pytest.raises(ValueError, match="scale"):
        preview_rect_to_sensor_box(0, 0, 1, 1, math.nan, 1280, 960)
