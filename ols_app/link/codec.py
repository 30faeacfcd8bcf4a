"""msgpack encoding of link messages, with validation and size limits on decode.

Wire form of one message (one ZeroMQ frame): a msgpack map
``{"v": PROTOCOL_VERSION, "k": kind, "d": {field: value, ...}}``. The fields sit in their
own map because a message field may itself be named ``v`` (an observation's pixel row).

decode() never trusts its input: it refuses oversized data before unpacking, unpacks with
length limits (a header claiming a 4 GB string is refused, not allocated), names an unknown
kind or a foreign protocol version, and builds the message through its validating
constructor. Every failure is a LinkError whose ``reason`` the transports count.
"""
from __future__ import annotations

from dataclasses import MISSING
from typing import Any, Collection

import msgpack

from ols_app.link.errors import LinkError
from ols_app.link.messages import MESSAGE_TYPES, PROTOCOL_VERSION, Message, _short

# Largest encoded message of each kind, bytes. Commands carry an appearance template
# (cue) of up to 200 kB; previews a scaled JPEG of up to 2 MB.
MAX_MESSAGE_BYTES: dict[str, int] = {
    "hello": 64 * 1024,
    "status": 64 * 1024,
    "observation": 64 * 1024,
    "heartbeat": 64 * 1024,
    "reply": 256 * 1024,
    "command": 256 * 1024,
    "preview": 2 * 1024 * 1024 + 64 * 1024,
}
_MAX_CONTAINER = 100_000  # items in one msgpack array or map


def encode(msg: Message) -> bytes:
    """The wire bytes of a message (see the module docstring); LinkError if it is too large."""
    kind = getattr(type(msg), "KIND", None)
    if kind not in MESSAGE_TYPES or not isinstance(msg, MESSAGE_TYPES[kind]):
        raise LinkError(f"encode: expected a link message (one of {', '.join(MESSAGE_TYPES)}), "
                        f"got {type(msg).__name__}", reason="not_message")
    try:
        data = msgpack.packb({"v": PROTOCOL_VERSION, "k": kind, "d": msg.fields_dict()},
                             use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:  # only if a field escaped validation
        raise LinkError(f"{kind}: cannot encode ({exc})", reason="encode", kind=kind) from None
    limit = MAX_MESSAGE_BYTES[kind]
    if len(data) > limit:
        raise LinkError(f"{kind}: encoded size {len(data)} bytes exceeds the limit of {limit} bytes",
                        reason="oversize", kind=kind)
    return data


def decode(data: Any, kinds: Collection[str] | None = None) -> Message:
    """Check and decode wire bytes into a message.

    `kinds` restricts which kinds are acceptable (a command socket takes only commands);
    the size limit applied before unpacking is the largest of those kinds' limits.
    Raises LinkError naming the kind, the field and what was expected.
    """
    allowed = tuple(MESSAGE_TYPES) if kinds is None else tuple(kinds)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise LinkError(f"decode: expected bytes, got {type(data).__name__}", reason="not_bytes")
    size = len(data)
    limit = max(MAX_MESSAGE_BYTES[k] for k in allowed)
    if size > limit:
        raise LinkError(f"message of {size} bytes exceeds the limit of {limit} bytes for "
                        f"{'/'.join(allowed)}", reason="oversize")
    if size == 0:
        raise LinkError("empty message (expected a msgpack map)", reason="malformed")
    try:
        obj = msgpack.unpackb(
            data, raw=False, use_list=True, strict_map_key=True,
            max_str_len=limit, max_bin_len=limit, max_ext_len=0,
            max_array_len=min(limit, _MAX_CONTAINER), max_map_len=min(limit, _MAX_CONTAINER))
    except Exception as exc:  # msgpack raises several types for bad input; all mean one thing
        raise LinkError(f"not a valid msgpack message ({type(exc).__name__}: "
                        f"{_short(str(exc))})", reason="malformed") from None
    if not isinstance(obj, dict):
        raise LinkError(f"expected a msgpack map with 'v', 'k' and 'd', got {type(obj).__name__}",
                        reason="not_map")
    kind = obj.get("k")
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise LinkError(f"message has no protocol version 'v' (got {_short(version)}); "
                        f"this side speaks version {PROTOCOL_VERSION}", reason="version",
                        kind=kind if isinstance(kind, str) else None)
    if version != PROTOCOL_VERSION:
        raise LinkError(f"protocol version {version} is not spoken here (this side speaks "
                        f"version {PROTOCOL_VERSION})", reason="version",
                        kind=kind if isinstance(kind, str) else None)
    if not isinstance(kind, str) or kind not in MESSAGE_TYPES:
        raise LinkError(f"unknown message kind {_short(kind)} (expected one of "
                        f"{', '.join(MESSAGE_TYPES)})", reason="unknown_kind")
    if kind not in allowed:
        raise LinkError(f"unexpected message kind '{kind}' here (expected {'/'.join(allowed)})",
                        reason="unexpected_kind", kind=kind)
    body = obj.get("d")
    msg_id = None
    if isinstance(body, dict):
        ident = body.get("id")
        if isinstance(ident, int) and not isinstance(ident, bool) and 0 <= ident < 2**63:
            msg_id = ident
    if size > MAX_MESSAGE_BYTES[kind]:
        raise LinkError(f"{kind}: message of {size} bytes exceeds the limit of "
                        f"{MAX_MESSAGE_BYTES[kind]} bytes", reason="oversize", kind=kind,
                        msg_id=msg_id)
    extra = set(obj) - {"v", "k", "d"}
    if extra:
        raise LinkError(f"{kind}: unknown envelope key(s) {_short(sorted(map(str, extra)))} "
                        f"(expected only 'v', 'k', 'd')", reason="unknown_field", kind=kind,
                        msg_id=msg_id)
    if not isinstance(body, dict):
        raise LinkError(f"{kind}: expected the fields as a map under 'd', got "
                        f"{type(body).__name__}", reason="not_map", kind=kind)
    cls = MESSAGE_TYPES[kind]
    names = cls.__dataclass_fields__
    unknown = [k for k in body if k not in names]
    if unknown:
        raise LinkError(f"{kind}.{_short(unknown[0])}: unknown field (expected "
                        f"{', '.join(names)})", reason="unknown_field", kind=kind,
                        field=str(unknown[0]), msg_id=msg_id)
    required = [n for n, f in names.items() if f.default is MISSING and f.default_factory is MISSING]
    missing = [n for n in required if n not in body]
    if missing:
        raise LinkError(f"{kind}.{missing[0]}: missing field", reason="missing_field",
                        kind=kind, field=missing[0], msg_id=msg_id)
    try:
        return cls(**body)
    except LinkError:
        raise
    except Exception as exc:  # a validator met a value it did not foresee: still a bad field
        raise LinkError(f"{kind}: invalid fields ({type(exc).__name__}: {_short(str(exc))})",
                        reason="bad_field", kind=kind, msg_id=msg_id) from None

__all__ = ["MAX_MESSAGE_BYTES", "encode", "decode"]
