"""The link's one error type: what was wrong with a message, a key or a peer."""
from __future__ import annotations

from ols_app.errors import OlsError


class LinkError(OlsError):
    """A message, key file, address or peer on the station link is unusable.

    ``reason`` is a short machine key (the transports count rejected messages by it,
    e.g. ``'malformed'``, ``'oversize'``, ``'version'``, ``'unknown_kind'``, ``'bad_field'``,
    ``'timeout'``); ``kind`` and ``field`` name the message kind and field when known;
    ``msg_id`` is the command id of a rejected command when it could be read (so the
    station can still answer with an error reply).
    """

    def __init__(
        self,
        message: str,
        *,
        reason: str = "link",
        kind: str | None = None,
        field: str | None = None,
        msg_id: int | None = None,
    ) -> None:
        super().__init__(message)
        self.reason = reason
        self.kind = kind
        self.field = field
        self.msg_id = msg_id
