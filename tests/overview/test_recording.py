"""MCAP recording: write, rotate, close, read back, recover after a kill."""
from __future__ import annotations

import base64
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from ols_app.overview.recording import (Recorder, RecordingError, is_complete, read_recording,
                                        recover)

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000.0


def mcap_messages(path: Path):
    """(schema, channel, message) via mcap's own seeking reader (needs the summary)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None, f"{path} has no summary"
        return list(reader.iter_messages(log_time_order=False)), summary


def test_write_close_read_back(tmp_path):
    jpeg = bytes(range(256)) * 3
    cov = np.array([[4.0, 0.5, 0.1], [0.5, 9.0, 0.2], [0.1, 0.2, 16.0]])
    with Recorder(tmp_path, prefix="run") as rec:
        for i in range(100):
            rec.record("/station/a/observation", T0 + i * 0.0301 + 1e-4,
                       {"seq": i, "az": 0.1 + i * 1e-3, "el": math.pi / 7, "box": [1, 2, 3, 4],
                        "ok": True, "target": None, "blob": b"\x00\x01"})
        rec.record_image("/station/a/preview", T0 + 0.25, jpeg, "a/camera")
        rec.record_location("/track/T1/fix", T0 + 0.5, 47.123456789012345, 8.987654321098765,
                            612.34567, cov, frame_id="T1")
        path = rec.path
        assert rec.messages == 102
    assert rec.closed and rec.path is None
    assert path.name.startswith("run_") and path.suffix == ".mcap"
    assert is_complete(path)

    msgs, summary = mcap_messages(path)
    assert summary.statistics.message_count == 102 == len(msgs)
    by_topic = {}
    for schema, channel, message in msgs:
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        by_topic.setdefault(channel.topic, []).append((schema, message))
    assert len(by_topic["/station/a/observation"]) == 100

    schema, message = by_topic["/station/a/preview"][0]
    assert schema.name == "foxglove.CompressedImage"
    img = json.loads(message.data)
    assert set(img) == {"timestamp", "frame_id", "data", "format"}
    assert img["timestamp"] == {"sec": 1_700_000_000, "nsec": 250_000_000}
    assert img["frame_id"] == "a/camera" and img["format"] == "jpeg"
    assert base64.b64decode(img["data"]) == jpeg
    assert message.log_time == 1_700_000_000_250_000_000

    schema, message = by_topic["/track/T1/fix"][0]
    assert schema.name == "foxglove.LocationFix"
    fix = json.loads(message.data)
    assert fix["latitude"] == 47.123456789012345 and fix["longitude"] == 8.987654321098765
    assert fix["altitude"] == 612.34567
    assert fix["position_covariance"] == [4.0, 0.5, 0.1, 0.5, 9.0, 0.2, 0.1, 0.2, 16.0]
    assert fix["position_covariance_type"] == 3      # KNOWN
    assert fix["timestamp"] == {"sec": 1_700_000_000, "nsec": 500_000_000}

    back = list(read_recording(path, topics="/station/a/observation"))
    assert [p["seq"] for _, _, p in back] == list(range(100))
    for i, (topic, t, p) in enumerate(back):
        assert t == T0 + i * 0.0301 + 1e-4                 # exact round trip of the float
        assert p["az"] == 0.1 + i * 1e-3 and p["el"] == math.pi / 7
        assert p["box"] == [1, 2, 3, 4] and p["ok"] is True and p["target"] is None
        assert base64.b64decode(p["blob"]) == b"\x00\x01"


def test_payload_types_and_derived_schema(tmp_path):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Msg:
        station: str
        t: float
        values: tuple

    with Recorder(tmp_path, flush_s=None) as rec:
        rec.record("/m", T0, Msg("a", T0, (1.5, 2.5)))
        rec.record("/n", T0, {"x": np.float32(0.5), "arr": np.arange(3), "bad": float("nan"),
                              "flag": np.bool_(True)})
        path = rec.path
    out = {topic: p for topic, _, p in read_recording(path)}
    assert out["/m"] == {"station": "a", "t": T0, "values": [1.5, 2.5]}
    assert out["/n"] == {"x": 0.5, "arr": [0, 1, 2], "bad": None, "flag": True}
    msgs, _ = mcap_messages(path)
    schema = json.loads(next(s for s, c, _ in msgs if c.topic == "/m").data)
    assert schema["properties"]["values"] == {"type": "array", "items": {"type": "number"}}
    assert schema["properties"]["station"] == {"type": "string"}


def test_rotation_by_size(tmp_path):
    max_bytes = 32768
    rec = Recorder(tmp_path, max_bytes=max_bytes, max_seconds=None, chunk_size=4096, flush_s=None)
    rng = np.random.default_rng(1)
    for i in range(3000):
        rec.record("/obs", T0 + i * 0.01, {"i": i, "noise": rng.random(4)})
    rec.close()
    paths = rec.paths
    assert len(paths) >= 3
    assert [int(p.stem.rsplit("_", 1)[1]) for p in paths] == list(range(1, len(paths) + 1))
    seen = []
    for p in paths:
        assert is_complete(p)
        assert p.stat().st_size <= max_bytes
        msgs, summary = mcap_messages(p)
        assert summary.statistics.message_count == len(msgs) > 0
        seen += [json.loads(m.data)["i"] for _, _, m in msgs]
    assert seen == list(range(3000))
    assert rec.bytes == sum(p.stat().st_size for p in paths)


def test_rotation_by_duration(tmp_path):
    rec = Recorder(tmp_path, max_seconds=1.0, flush_s=None)
    for i in range(51):                       # t = 0.0 .. 5.0 s after T0
        rec.record("/obs", T0 + i / 10, {"i": i})
    rec.close()
    # A file takes messages until they span 1 s: [0..9], [10..19], ..., [50].
    groups = [[p["i"] for _, _, p in read_recording(path)] for path in rec.paths]
    assert groups == [list(range(k, min(k + 10, 51))) for k in range(0, 51, 10)]
    for path in rec.paths:
        ts = [t for _, t, _ in read_recording(path)]
        assert max(ts) - min(ts) < 1.0


def test_concurrent_writers(tmp_path):
    rec = Recorder(tmp_path, chunk_size=2048, max_bytes=65536, flush_s=0.05)

    def work(k):
        for i in range(400):
            rec.record(f"/w{k}", T0 + i * 1e-3, {"k": k, "i": i})

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    rec.close()
    per = {k: [] for k in range(4)}
    for path in rec.paths:
        assert is_complete(path)
        for _, _, p in read_recording(path):
            per[p["k"]].append(p["i"])
    assert all(per[k] == list(range(400)) for k in range(4))
    assert rec.messages == 1600


def test_background_flush_puts_data_on_disk(tmp_path):
    rec = Recorder(tmp_path, flush_s=0.05)
    try:
        for i in range(5):
            rec.record("/obs", T0 + i, {"i": i})
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            got = [p["i"] for _, _, p in read_recording(rec.path)]   # the open, footer-less file
            if got == list(range(5)):
                break
            time.sleep(0.02)
        assert got == list(range(5))
        assert not is_complete(rec.path)
    finally:
        rec.close()
    assert is_complete(rec.paths[0])


CHILD = r"""
import sys
from ols_app.overview.recording import Recorder
rec = Recorder(sys.argv[1], prefix="killed", chunk_size=1 << 24, flush_s=None)
print(rec.path, flush=True)
i = 0
while True:
    rec.record("/obs", 1.7e9 + i * 0.01, {"i": i, "pad": "x" * 200})
    i += 1
    if i % 20 == 0:
        rec.flush()
        print(i, flush=True)
"""


def test_recording_cut_by_sigkill_is_recovered(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                             text=True, env=env, cwd=REPO)
    try:
        path = Path(child.stdout.readline().strip())
        flushed = 0
        while flushed < 400:
            line = child.stdout.readline()
            assert line, "recording child died early"
            flushed = int(line)
        child.send_signal(signal.SIGKILL)      # mid-write: it never stops recording
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    assert not is_complete(path)
    with open(path, "rb") as fh, pytest.raises(Exception):
        make_reader(fh).get_summary()          # mcap itself cannot open the cut file

    cut = [p["i"] for _, _, p in read_recording(path)]
    out, n = recover(path)
    assert out != path and out.exists() and path.exists()
    assert n >= flushed                        # everything reported flushed is back
    assert n % 20 == 0                         # whole flushed chunks, nothing torn
    assert cut == list(range(n))
    msgs, summary = mcap_messages(out)         # the recovered file opens with mcap's reader
    assert summary.statistics.message_count == n == len(msgs)
    assert [json.loads(m.data)["i"] for _, _, m in msgs] == list(range(n))
    assert [t for _, t, _ in read_recording(out)] == [1.7e9 + i * 0.01 for i in range(n)]
    assert is_complete(out)


def test_recover_at_every_kind_of_cut(tmp_path):
    rec = Recorder(tmp_path, chunk_size=1 << 20, flush_s=None)
    for i in range(300):
        rec.record("/obs", T0 + i, {"i": i, "v": i * 0.5})
        if i % 10 == 9:
            rec.flush()                         # one chunk per 10 messages
    rec.close()
    full = rec.paths[0].read_bytes()
    _, summary = mcap_messages(rec.paths[0])
    ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes)
    assert len(ends) == 30
    for cut in list(range(8, len(full), max(1, len(full) // 53))) + [len(full) - 1, len(full)]:
        cut_path = tmp_path / f"cut_{cut}.mcap"
        cut_path.write_bytes(full[:cut])
        expected = 10 * sum(1 for e in ends if e <= cut)
        out, n = recover(cut_path)
        assert n == expected, f"cut at {cut}"
        assert [p["i"] for _, _, p in read_recording(out)] == list(range(expected))
        assert is_complete(out)


def test_bad_input_is_named(tmp_path):
    rec = Recorder(tmp_path, flush_s=None)
    cases = [
        (lambda: rec.record("/x", -1.0, {}), "t"),
        (lambda: rec.record("/x", float("nan"), {}), "t"),
        (lambda: rec.record("", T0, {}), "topic"),
        (lambda: rec.record("/x", T0, [1, 2]), "payload"),
        (lambda: rec.record("/x", T0, {"a": {"b": object()}}), "payload.a.b"),
        (lambda: rec.record_image("/i", T0, b"", "cam"), "jpeg"),
        (lambda: rec.record_image("/i", T0, b"\xff", "cam", format="bmp"), "format"),
        (lambda: rec.record_location("/f", T0, 91.0, 0.0, 0.0), "lat"),
        (lambda: rec.record_location("/f", T0, 0.0, 0.0, 0.0, np.eye(2)), "covariance"),
    ]
    for call, name in cases:
        with pytest.raises(RecordingError, match=f"^{name}"):
            call()
    rec.record("/x", T0, {"a": 1})
    with pytest.raises(RecordingError, match="'/x'.*schema"):
        rec.record_image("/x", T0, b"\xff", "cam")
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.record("/x", T0, {"a": 1})
    for kwargs, name in (({"max_bytes": 10}, "max_bytes"), ({"max_seconds": 0}, "max_seconds"),
                         ({"prefix": "a/b"}, "prefix"), ({"flush_s": -1}, "flush_s")):
        with pytest.raises(RecordingError, match=f"^{name}"):
            Recorder(tmp_path, **kwargs)
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecordingError, match="directory"):
        Recorder(tmp_path / "file" / "sub")
    with pytest.raises(RecordingError, match="not an MCAP"):
        list(read_recording(tmp_path / "file"))
    with pytest.raises(RecordingError, match="out_path"):
        recover(rec.paths[0], rec.paths[0])
