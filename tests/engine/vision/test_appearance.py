import struct
import zlib

import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import UnitGeometry, camera_pose, pixel_to_world_ray
from ols_app.engine.vision.appearance import AppearanceModel, resample_patch
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.tracker import LongTermTracker
from ols_app.sim.render import Clouds, Environment, Noise, Renderer, SceneObject

CAM = CameraModel.from_datasheet(640, 480, 7.5e-6, 7e-3)
GEOM = UnitGeometry(position=np.array([0.0, 0.0, 2.0]), heading=0.0)


def render_drone(uv, range_m, pan, tilt, seed, t=1.7e9):
    """A 0.6 m quadcopter whose centre projects to pixel uv, seen by a panned/tilted camera."""
    origin, ray = pixel_to_world_ray(GEOM, CAM, pan, tilt, np.asarray(uv, float))
    renderer = Renderer(CAM, Environment(clouds=Clouds(cover=0.3, seed=seed)), Noise(seed=seed))
    drone = SceneObject(origin + range_m * ray, 0.6, -70.0, "drone", id="d")
    return renderer.render(camera_pose(GEOM, pan, tilt), t, [drone])


@pytest.fixture(scope="module")
def learnt():
    """The model a tracker learnt from a user's box round a drone in one view."""
    img = render_drone((300, 200), 25.0, 0.0, 0.5, seed=1)
    tracker = LongTermTracker()
    tracker.init(img, (285.0, 185.0, 30.0, 30.0))
    return tracker.appearance()


def test_bytes_round_trip_is_exact_and_compact(learnt):
    data = learnt.to_bytes()
    assert len(data) < 40_000
    back = AppearanceModel.from_bytes(data)
    np.testing.assert_array_equal(back.positives, learnt.positives)
    np.testing.assert_array_equal(back.negatives, learnt.negatives)
    np.testing.assert_array_equal(back.reference, learnt.reference)
    assert back.size == learnt.size and back.polarity == learnt.polarity == -1
    assert back.extent_px == learnt.extent_px <= max(learnt.size)
    assert back.created == learnt.created and back.reference_scale == learnt.reference_scale
    assert back.to_bytes() == data
    # no pickle anywhere: the record is the documented magic + fixed header
    assert data[:6] == b"OLSAPM"


def test_model_found_on_another_rendering_of_the_same_target(learnt):
    # another station: another place in the frame, another cloud field and noise, 8 % nearer
    other = render_drone((420, 310), 23.0, 0.05, 0.5, seed=7, t=1.7e9 + 40)
    model = AppearanceModel.from_bytes(learnt.to_bytes())
    hits = model.match(other)
    assert hits, "nothing matched"
    (x, y, w, h), score = hits[0]
    assert np.hypot(x + w / 2 - 420.0, y + h / 2 - 310.0) < 3.0
    assert score > 0.8 and all(s <= score for _, s in hits)
    # the runner-up is clearly worse: the match is not a coin toss among sky patches
    assert len(hits) == 1 or hits[1][1] < score - 0.1
    # a tracker started from the model alone re-finds it and carries on tracking
    tracker = LongTermTracker.from_appearance(model)
    assert tracker.state.value == "LOST"
    r = tracker.update(other)
    assert r.state.value == "REACQUIRED" and np.hypot(r.u - 420.0, r.v - 310.0) < 3.0
    moved = render_drone((424, 312), 23.0, 0.05, 0.5, seed=7, t=1.7e9 + 40.04)
    r = tracker.update(moved)
    assert r.state.value == "TRACKING" and np.hypot(r.u - 424.0, r.v - 312.0) < 3.0


def test_match_in_a_region_and_at_a_scale(learnt):
    other = render_drone((420, 310), 25.0, 0.05, 0.5, seed=7)
    hits = learnt.match(other, region=(380.0, 280.0, 80.0, 60.0), scale_hint=1.0)
    assert hits and np.hypot(hits[0][0][0] + hits[0][0][2] / 2 - 420, hits[0][0][1] + hits[0][0][3] / 2 - 310) < 3
    with pytest.raises(VisionError, match="outside"):
        learnt.match(other, region=(1000.0, 1000.0, 10.0, 10.0))
    with pytest.raises(VisionError, match="scale_hint"):
        learnt.match(other, scale_hint=-1.0)


def test_similarity_prefers_positives_and_learns_negatives():
    rng = np.random.default_rng(0)
    img = rng.normal(100, 3, (60, 60)).astype(np.float32)
    img[20:30, 20:30] -= 40  # a dark square target
    img[40:50, 5:15] += 40   # a bright square elsewhere
    model = AppearanceModel.from_image(img, (16.5, 16.5, 18, 18))
    target = model.features(img, [(16.5, 16.5, 18, 18)])
    other = model.features(img, [(1.5, 36.5, 18, 18)])
    sr_t, sp_t, _ = model.similarity(target)
    sr_o, _, _ = model.similarity(other)
    assert sp_t[0] > 0.99 and sr_t[0] > sr_o[0]
    model.add_negative(resample_patch(img, (1.5, 36.5, 18, 18), model.patch_size))
    assert model.similarity(other)[0][0] < 0.5 < model.similarity(target)[0][0]
    # capped: old examples are replaced, the first positive (the selection) is kept
    first = model.positives[0].copy()
    for _ in range(model.max_positives + 5):
        model.add_positive(rng.normal(0, 1, (model.patch_size, model.patch_size)))
    assert len(model.positives) == model.max_positives
    np.testing.assert_array_equal(model.positives[0], first)


def corrupt(data: bytes, offset: int, value: int) -> bytes:
    b = bytearray(data)
    b[offset] = value
    return bytes(b)


def reseal(body: bytes) -> bytes:
    """A record with a valid CRC, to reach the field checks behind it."""
    return body + struct.pack("<I", zlib.crc32(body))


def test_corrupt_bytes_are_refused_with_a_reason(learnt):
    data = learnt.to_bytes()
    with pytest.raises(VisionError, match="CRC"):
        AppearanceModel.from_bytes(corrupt(data, 100, data[100] ^ 0xFF))
    with pytest.raises(VisionError, match="too short"):
        AppearanceModel.from_bytes(data[:10])
    with pytest.raises(VisionError, match="announces"):
        AppearanceModel.from_bytes(data[:-5])
    with pytest.raises(VisionError, match="magic"):
        AppearanceModel.from_bytes(b"XXXXXX" + data[6:])
    with pytest.raises(VisionError, match="version"):
        AppearanceModel.from_bytes(reseal(data[:6] + struct.pack("<H", 99) + data[8:-4]))
    with pytest.raises(VisionError, match="must be bytes"):
        AppearanceModel.from_bytes("not bytes")  # type: ignore[arg-type]
    # a non-finite size in an otherwise well-formed record (size w follows the magic and 6 shorts)
    bad = data[:18] + struct.pack("<d", float("nan")) + data[26:-4]
    with pytest.raises(VisionError, match="size w"):
        AppearanceModel.from_bytes(reseal(bad))


def test_construction_checks():
    with pytest.raises(VisionError, match="positive patch"):
        AppearanceModel(np.zeros((0, 15, 15), np.uint8), None, (10, 10), np.zeros((5, 5), np.uint8))
    with pytest.raises(VisionError, match="size"):
        AppearanceModel(np.zeros((1, 15, 15), np.uint8), None, (0, 10), np.zeros((5, 5), np.uint8))
