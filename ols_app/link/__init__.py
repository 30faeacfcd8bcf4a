"""Station <-> overview link: versioned messages, msgpack codec, ZeroMQ transport, CURVE keys.

The transport (``ols_app.link.transport``: StationServer, StationClient) and the key files
(``ols_app.link.keys``) are imported from their modules; the message types and the codec
are re-exported here.
"""
from ols_app.link.codec import MAX_MESSAGE_BYTES, decode, encode
from ols_app.link.errors import LinkError
from ols_app.link.messages import (
    PROTOCOL_VERSION, Command, Heartbeat, Hello, Message, Observation, Preview, Reply, Status,
)

__all__ = [
    "PROTOCOL_VERSION", "MAX_MESSAGE_BYTES", "LinkError", "Message", "Hello", "Status", "Observation",
    "Preview", "Command", "Reply", "Heartbeat", "encode", "decode",
]
