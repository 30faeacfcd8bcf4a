"""Recording of everything the overview sees to MCAP files that Foxglove opens.

Layout: chunked MCAP (zstd), one JSON-schema channel per topic, JSON message bodies.
Schemas and channels are written inside the chunks that first use them, and every
chunk carries a CRC, so a file cut short by a kill (no summary, no footer) is still
readable chunk by chunk up to the cut: `recover()` rewrites those messages into a
complete file. A background thread finishes the open chunk every `flush_s` seconds, so
a kill loses at most that much.

Times are float UTC seconds at the interface and integer nanoseconds in the file
(`log_time`, the time of the event; `publish_time`, the wall-clock time of recording).
"""
from __future__ import annotations

import atexit
import base64
import dataclasses
import enum
import json
import logging
import math
import os
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from ols_app.errors import OlsError

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
LIBRARY = "ols"

# Bytes one message adds to a file besides its body: the message record (opcode,
# length, channel, sequence, two times) and its entry in the chunk's message index.
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8 + 16
# Bytes a finished file adds at its end per chunk (chunk index) and once (summary).
_CHUNK_INDEX_BYTES = 120
_SUMMARY_BYTES = 1024

IMAGE_FORMATS = ("jpeg", "png", "webp", "avif")

_TIME_SCHEMA = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}

# The JSON schemas Foxglove documents for these names (it recognises them by name).
COMPRESSED_IMAGE_SCHEMA: dict = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}

LOCATION_FIX_SCHEMA: dict = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number"},
        "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {"type": "array", "items": {"type": "number"},
                                "minItems": 9, "maxItems": 9},
        "position_covariance_type": {"type": "integer", "minimum": 0, "maximum": 3},
    },
    "required": ["timestamp", "frame_id", "latitude", "longitude", "altitude",
                 "position_covariance", "position_covariance_type"],
}

COVARIANCE_UNKNOWN = 0
COVARIANCE_KNOWN = 3


class RecordingError(OlsError, ValueError):
    """A recording cannot be written or read: the message names the file and what failed."""


# ---------------------------------------------------------------- conversions

def _ns(t: float, name: str = "t") -> int:
    """UTC seconds -> integer nanoseconds, exact to the float (no 1e9 multiply rounding)."""
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise RecordingError(f"{name}: expected UTC seconds as a number, got {type(t).__name__}")
    t = float(t)
    if not math.isfinite(t) or t < 0.0:
        raise RecordingError(f"{name}: expected finite non-negative UTC seconds, got {t!r}")
    sec = math.floor(t)
    return sec * 1_000_000_000 + round((t - sec) * 1e9)   # t - sec is exact


def _seconds(ns: int) -> float:
    """Integer nanoseconds -> UTC seconds (int / int is correctly rounded)."""
    return ns / 1_000_000_000


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _jsonable(value: Any, where: str) -> Any:
    """A payload value -> JSON types. bytes become base64 text; non-finite floats null."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None   # JSON has no NaN/inf
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, enum.Enum):
        return _jsonable(value.value, where)
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise RecordingError(f"payload{where}: keys must be strings, got {k!r}")
            out[k] = _jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise RecordingError(f"payload{where}: cannot record a {type(value).__name__}; "
                         "expected numbers, strings, bytes, lists, dicts or arrays")


def _derive_schema(value: Any, original: Any = None) -> dict:
    """A JSON schema describing `value` (already JSON types); `original` tells bytes apart."""
    if isinstance(original, (bytes, bytearray, memoryview)):
        return {"type": "string", "contentEncoding": "base64"}
    if value is None:
        return {}
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, dict):
        orig = original if isinstance(original, Mapping) else {}
        if dataclasses.is_dataclass(original) and not isinstance(original, type):
            orig = {f.name: getattr(original, f.name) for f in dataclasses.fields(original)}
        return {"type": "object",
                "properties": {k: _derive_schema(v, orig.get(k)) for k, v in value.items()}}
    if isinstance(value, list):
        first = original[0] if isinstance(original, (list, tuple)) and original else None
        return {"type": "array", "items": _derive_schema(value[0], first) if value else {}}
    return {}


# ---------------------------------------------------------------- the recorder

class _OpenFile:
    """One MCAP file being written: its writer, channels and counters."""

    def __init__(self, path: Path, chunk_size: int):
        self.path = path
        self.stream = open(path, "xb")
        self.writer = Writer(self.stream, chunk_size=chunk_size,
                             compression=CompressionType.ZSTD)
        self.writer.start(profile="", library=LIBRARY)
        self.stream.flush()
        self.channels: dict[str, int] = {}
        self.sequence: dict[int, int] = {}
        self.first_ns: int | None = None
        self.messages = 0
        self.chunks = 0
        self.pending = 0          # body + overhead bytes not yet in a finished chunk
        self.pending_messages = 0
        self.chunk_size = chunk_size

    def estimated_size(self) -> int:
        """Bytes the file would have if finished now (pending data counted uncompressed)."""
        return (self.stream.tell() + self.pending + _SUMMARY_BYTES
                + _CHUNK_INDEX_BYTES * (self.chunks + 1))

    def flush(self) -> None:
        if self.pending_messages:
            self.chunks += 1
        self.writer.flush()        # finishes the open chunk and flushes the stream
        self.pending = 0
        self.pending_messages = 0

    def close(self) -> int:
        if self.pending_messages:
            self.chunks += 1
        self.writer.finish()
        self.stream.close()
        return self.path.stat().st_size


class Recorder:
    """Writes topics to rotated MCAP files in `directory`; thread-safe.

    Files are named `{prefix}_{UTC start}_{n:04d}.mcap`, n counting from 1. A new file
    starts when the current one would exceed `max_bytes` (pending data estimated before
    compression) or when its messages span `max_seconds` of event time (t). Pass None to
    disable either. `flush_s` is the most data (seconds of wall time) a kill can lose;
    None disables the background flush (then only `flush()`, a full chunk, a rotation or
    `close()` put data on disk).
    """

    def __init__(self, directory: str | os.PathLike, prefix: str = "ols",
                 max_bytes: int | None = 256 * 1024 * 1024, max_seconds: float | None = 900.0,
                 chunk_size: int = 512 * 1024, flush_s: float | None = 1.0):
        if not isinstance(prefix, str) or not prefix or any(c in prefix for c in "/\\\0"):
            raise RecordingError(f"prefix: expected a non-empty file name part, got {prefix!r}")
        if max_bytes is not None and (not isinstance(max_bytes, int) or max_bytes < 16384):
            raise RecordingError(f"max_bytes: expected an integer >= 16384 or None, got {max_bytes!r}")
        if max_seconds is not None and not (isinstance(max_seconds, (int, float))
                                            and math.isfinite(max_seconds) and max_seconds > 0):
            raise RecordingError(f"max_seconds: expected a positive number of seconds or None, "
                                 f"got {max_seconds!r}")
        if not isinstance(chunk_size, int) or chunk_size < 1024:
            raise RecordingError(f"chunk_size: expected an integer >= 1024 bytes, got {chunk_size!r}")
        if flush_s is not None and not (isinstance(flush_s, (int, float))
                                        and math.isfinite(flush_s) and flush_s > 0):
            raise RecordingError(f"flush_s: expected a positive number of seconds or None, got {flush_s!r}")
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"directory: cannot create recording directory "
                                 f"{str(self.directory)!r}: {exc.strerror or exc}") from exc
        if not self.directory.is_dir():
            raise RecordingError(f"directory: {str(self.directory)!r} is not a directory")
        self.prefix = prefix
        self.max_bytes = max_bytes
        self.max_ns = None if max_seconds is None else int(max_seconds * 1e9)
        self.chunk_size = chunk_size
        self.flush_s = flush_s
        self._stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self._lock = threading.RLock()
        self._topics: dict[str, tuple[str, bytes]] = {}   # topic -> (schema name, schema json)
        self._file: _OpenFile | None = None
        self._index = 0
        self._paths: list[Path] = []
        self._closed_bytes = 0
        self._messages = 0
        self._closed = False
        self._last_flush = time.monotonic()
        self._open_next()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if flush_s is not None:
            self._flusher = threading.Thread(target=self._flush_loop, name="ols-recorder-flush",
                                             daemon=True)
            self._flusher.start()
        atexit.register(self.close)

    # -- public state
    @property
    def path(self) -> Path | None:
        """The file being written (None once closed)."""
        with self._lock:
            return None if self._file is None else self._file.path

    @property
    def paths(self) -> list[Path]:
        """Every file of this recording, in order (the open one last)."""
        with self._lock:
            return list(self._paths)

    @property
    def bytes(self) -> int:
        """Bytes on disk (finished files plus what the open file holds so far)."""
        with self._lock:
            open_bytes = 0 if self._file is None else self._file.stream.tell()
            return self._closed_bytes + open_bytes

    @property
    def messages(self) -> int:
        """Messages recorded since the recorder started, over all files."""
        with self._lock:
            return self._messages

    @property
    def closed(self) -> bool:
        return self._closed

    def stats(self) -> dict:
        """{'path', 'bytes', 'messages', 'files'} for a status display."""
        with self._lock:
            return {"path": None if self.path is None else str(self.path), "bytes": self.bytes,
                    "messages": self._messages, "files": len(self._paths)}

    # -- writing
    def record(self, topic: str, t: float, payload: Any, schema: Mapping | None = None,
               schema_name: str | None = None) -> None:
        """Record `payload` (a dict, or a dataclass such as a link message) on `topic`.

        `t` is the event's UTC time in seconds (the message's log_time). The topic's JSON
        schema is `schema` or, if None, derived from the first payload; bytes values are
        stored as base64 text and non-finite floats as null.
        """
        self._check_topic(topic)
        ns = _ns(t)
        if schema is not None and not isinstance(schema, Mapping):
            raise RecordingError(f"schema: expected a JSON schema dict or None, got {type(schema).__name__}")
        if not (isinstance(payload, Mapping)
                or (dataclasses.is_dataclass(payload) and not isinstance(payload, type))):
            raise RecordingError(f"payload: expected a dict or a dataclass, got {type(payload).__name__}")
        body = _jsonable(payload, "")
        data = json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")
        name = schema_name or (schema.get("title") if schema else None) or \
            "ols." + topic.strip("/").replace("/", ".")
        with self._lock:
            if topic not in self._topics:
                sch = dict(schema) if schema is not None else _derive_schema(body, payload)
                if schema is None:
                    sch = {"title": name, **sch}
                self._topics[topic] = (name, json.dumps(sch, separators=(",", ":")).encode())
            elif schema is not None or schema_name is not None:
                self._check_same_schema(topic, name, schema)
            self._write(topic, ns, data)

    def record_image(self, topic: str, t: float, jpeg: bytes, frame_id: str,
                     format: str = "jpeg") -> None:
        """Record a compressed image (JPEG by default) as foxglove.CompressedImage.

        `t` is the exposure time (UTC s); `frame_id` names the camera frame.
        """
        if not isinstance(jpeg, (bytes, bytearray, memoryview)) or len(jpeg) == 0:
            what = "empty bytes" if isinstance(jpeg, (bytes, bytearray, memoryview)) else type(jpeg).__name__
            raise RecordingError(f"jpeg: expected non-empty compressed image bytes, got {what}")
        if format not in IMAGE_FORMATS:
            raise RecordingError(f"format: expected one of {IMAGE_FORMATS}, got {format!r}")
        if not isinstance(frame_id, str):
            raise RecordingError(f"frame_id: expected a string, got {type(frame_id).__name__}")
        ns = _ns(t)
        payload = {"timestamp": _stamp(ns), "frame_id": frame_id,
                   "data": base64.b64encode(bytes(jpeg)).decode("ascii"), "format": format}
        self._record_known(topic, ns, payload, COMPRESSED_IMAGE_SCHEMA)

    def record_location(self, topic: str, t: float, lat: float, lon: float, alt: float,
                        covariance: Any = None, frame_id: str = "") -> None:
        """Record a position as foxglove.LocationFix (Foxglove's Map panel draws it).

        lat/lon in degrees (WGS84), alt ellipsoidal height (m), `covariance` the 3x3
        East-North-Up position covariance (m^2) at that point, or None if unknown.
        """
        for name, value, limit in (("lat", lat, 90.0), ("lon", lon, 180.0), ("alt", alt, None)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(float(value)) or (limit is not None and abs(float(value)) > limit):
                expect = f"a finite number in [-{limit}, {limit}] degrees" if limit else "a finite height in metres"
                raise RecordingError(f"{name}: expected {expect}, got {value!r}")
        if covariance is None:
            cov = [0.0] * 9
            kind = COVARIANCE_UNKNOWN
        else:
            arr = np.asarray(covariance, dtype=float)
            if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
                raise RecordingError(f"covariance: expected a finite 3x3 ENU matrix (m^2) or None, "
                                     f"got shape {arr.shape}")
            cov = [float(v) for v in arr.reshape(9)]     # row-major, as Foxglove wants
            kind = COVARIANCE_KNOWN
        ns = _ns(t)
        payload = {"timestamp": _stamp(ns), "frame_id": frame_id, "latitude": float(lat),
                   "longitude": float(lon), "altitude": float(alt),
                   "position_covariance": cov, "position_covariance_type": kind}
        self._record_known(topic, ns, payload, LOCATION_FIX_SCHEMA)

    def flush(self) -> None:
        """Finish the open chunk and hand it to the OS (it then survives a kill)."""
        with self._lock:
            if self._file is not None:
                self._file.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Finish the open file (summary, indexes, footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._file is not None:
                self._closed_bytes += self._file.close()
                self._file = None
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        atexit.unregister(self.close)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals
    @staticmethod
    def _check_topic(topic: str) -> None:
        if not isinstance(topic, str) or not topic:
            raise RecordingError(f"topic: expected a non-empty string, got {topic!r}")

    def _check_same_schema(self, topic: str, name: str, schema: Mapping | None) -> None:
        have_name, have_schema = self._topics[topic]
        if have_name != name or (schema is not None and json.loads(have_schema) != dict(schema)):
            raise RecordingError(f"topic {topic!r}: already recorded with schema {have_name!r}; "
                                 f"one topic carries one schema (got {name!r})")

    def _record_known(self, topic: str, ns: int, payload: dict, schema: dict) -> None:
        self._check_topic(topic)
        data = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode("utf-8")
        with self._lock:
            if topic not in self._topics:
                self._topics[topic] = (schema["title"], json.dumps(schema, separators=(",", ":")).encode())
            else:
                self._check_same_schema(topic, schema["title"], schema)
            self._write(topic, ns, data)

    def _write(self, topic: str, ns: int, data: bytes) -> None:
        """Under the lock: rotate if due, then add one message."""
        if self._closed or self._file is None:
            raise RecordingError("recorder is closed: start a new Recorder to record again")
        f = self._file
        if f.messages and self._due(f, ns, len(data)):
            self._rotate()
            f = self._file
        channel = f.channels.get(topic)
        if channel is None:
            name, schema = self._topics[topic]
            schema_id = f.writer.register_schema(name=name, encoding=SCHEMA_ENCODING, data=schema)
            channel = f.writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                schema_id=schema_id)
            f.channels[topic] = channel
            f.sequence[channel] = 0
            f.pending += len(schema) + len(topic) + 64
        seq = f.sequence[channel]
        f.sequence[channel] = seq + 1
        before = f.stream.tell()
        f.writer.add_message(channel_id=channel, log_time=ns, data=data,
                             publish_time=time.time_ns(), sequence=seq)
        if f.stream.tell() != before:       # the writer finished a full chunk
            f.chunks += 1
            f.pending = 0
            f.pending_messages = 0
        f.pending += len(data) + _MESSAGE_OVERHEAD
        f.pending_messages += 1
        if f.first_ns is None or ns < f.first_ns:
            f.first_ns = ns
        f.messages += 1
        self._messages += 1

    def _due(self, f: _OpenFile, ns: int, size: int) -> bool:
        if self.max_bytes is not None and f.estimated_size() + size + _MESSAGE_OVERHEAD > self.max_bytes:
            return True
        return (self.max_ns is not None and f.first_ns is not None
                and ns - f.first_ns >= self.max_ns)

    def _rotate(self) -> None:
        assert self._file is not None
        self._closed_bytes += self._file.close()
        self._file = None
        self._open_next()

    def _open_next(self) -> None:
        while True:
            self._index += 1
            path = self.directory / f"{self.prefix}_{self._stamp}_{self._index:04d}.mcap"
            try:
                self._file = _OpenFile(path, self.chunk_size)
                break
            except FileExistsError:
                continue      # a recorder started in the same second: take the next number
            except OSError as exc:
                raise RecordingError(f"cannot create recording file {str(path)!r}: "
                                     f"{exc.strerror or exc}") from exc
        self._paths.append(self._file.path)

    def _flush_loop(self) -> None:
        assert self.flush_s is not None
        while not self._stop.wait(self.flush_s / 2):
            with self._lock:
                if self._closed:
                    return
                due = time.monotonic() - self._last_flush >= self.flush_s
                if due and self._file is not None and self._file.pending_messages:
                    try:
                        self.flush()
                    except (OSError, ValueError) as exc:    # disk full, ...: say so, keep trying
                        log.error("recording flush to %s failed: %s", self._file.path, exc)
                elif due:
                    self._last_flush = time.monotonic()


# ---------------------------------------------------------------- reading and recovery

def _check_mcap(path: Path) -> int:
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            magic = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"cannot read recording {str(path)!r}: {exc.strerror or exc}") from exc
    if magic != MCAP_MAGIC:
        raise RecordingError(f"{str(path)!r} is not an MCAP recording (no MCAP magic at its start)")
    return size


def _walk(path: Path) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Every message readable from the start of `path`, in file order.

    Tolerates a file cut anywhere: it stops at the first record the cut spoils (a
    chunk whose CRC fails is skipped) instead of raising. Record lengths are bounded by
    the file size so a garbled length cannot ask for gigabytes.
    """
    size = _check_mcap(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as fh:
        records = StreamReader(fh, emit_chunks=True, validate_crcs=False,
                               record_size_limit=size).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:    # any failure past this point is the cut: stop here
                log.info("%s: reading stopped at byte %d (%s)", path, fh.tell(), type(exc).__name__)
                return
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:   # torn or corrupt chunk: its messages are lost
                    log.info("%s: skipped an unreadable chunk (%s)", path, type(exc).__name__)
                    continue
            else:
                inner = [record]
            for rec in inner:
                if isinstance(rec, Schema):
                    schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Channel):
                    channels.setdefault(rec.id, rec)
                elif isinstance(rec, Message):
                    channel = channels.get(rec.channel_id)
                    if channel is None:
                        continue          # its channel was in a lost chunk
                    yield schemas.get(channel.schema_id), channel, rec


def _decode(channel: Channel, data: bytes) -> Any:
    if channel.message_encoding == MESSAGE_ENCODING:
        return json.loads(data)
    return bytes(data)


def read_recording(path: str | os.PathLike, topics: Any = None) -> Iterator[tuple[str, float, Any]]:
    """Messages of a recording as (topic, t UTC s, payload), in the order they were recorded.

    Works on complete, recovered and cut-short files (a cut file yields what was flushed).
    JSON payloads come back as dicts (bytes fields as base64 text, as stored); other
    encodings as bytes. `topics`: a topic or a collection of topics to keep, or None.
    """
    if isinstance(topics, str):
        topics = {topics}
    elif topics is not None:
        topics = set(topics)
    for _schema, channel, message in _walk(Path(path)):
        if topics is None or channel.topic in topics:
            yield channel.topic, _seconds(message.log_time), _decode(channel, message.data)


def is_complete(path: str | os.PathLike) -> bool:
    """True if `path` is a finished MCAP file (footer and summary readable)."""
    path = Path(path)
    _check_mcap(path)
    try:
        with open(path, "rb") as fh:
            fh.seek(-len(MCAP_MAGIC), os.SEEK_END)
            if fh.read() != MCAP_MAGIC:
                return False
            fh.seek(0)
            return make_reader(fh).get_summary() is not None
    except Exception:
        return False


def recover(path: str | os.PathLike, out_path: str | os.PathLike | None = None) -> tuple[Path, int]:
    """Rewrite the readable messages of `path` (e.g. cut by a kill) into a complete file.

    Returns (out_path, number of messages recovered). `out_path` defaults to
    `<name>.recovered.mcap` beside the input; the input is never modified.
    """
    path = Path(path)
    out = Path(out_path) if out_path is not None else path.with_name(path.stem + ".recovered.mcap")
    if out.resolve() == path.resolve():
        raise RecordingError(f"out_path: must differ from the recording being recovered ({str(path)!r})")
    _check_mcap(path)
    count = 0
    tmp = out.with_name(out.name + ".part")
    try:
        with open(tmp, "wb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile="", library=LIBRARY)
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for schema, channel, message in _walk(path):
                if channel.id not in channel_ids:
                    new_schema = 0
                    if schema is not None:
                        if schema.id not in schema_ids:
                            schema_ids[schema.id] = writer.register_schema(
                                name=schema.name, encoding=schema.encoding, data=schema.data)
                        new_schema = schema_ids[schema.id]
                    channel_ids[channel.id] = writer.register_channel(
                        topic=channel.topic, message_encoding=channel.message_encoding,
                        schema_id=new_schema, metadata=dict(channel.metadata))
                writer.add_message(channel_id=channel_ids[channel.id], log_time=message.log_time,
                                   data=message.data, publish_time=message.publish_time,
                                   sequence=message.sequence)
                count += 1
            writer.finish()
        os.replace(tmp, out)
    except OSError as exc:
        raise RecordingError(f"cannot write recovered recording {str(out)!r}: "
                             f"{exc.strerror or exc}") from exc
    finally:
        if tmp.exists():
            tmp.unlink()
    return out, count


__all__ = ["Recorder", "RecordingError", "read_recording", "recover", "is_complete",
           "COMPRESSED_IMAGE_SCHEMA", "LOCATION_FIX_SCHEMA"]
