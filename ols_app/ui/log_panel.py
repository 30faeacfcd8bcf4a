"""The log: the back end's entries (newest last) and the console's own messages."""
from __future__ import annotations

import html
import time
from collections import deque

from PySide6 import QtWidgets

from ols_app.ui import format as fmt

LEVEL_COLOURS = {"debug": "#888888", "info": "#d0d0d0", "warning": "#f9a825", "error": "#ef5350"}
MAX_LINES = 5000


def _level(level) -> str:
    text = str(level).lower()
    if text.isdigit():  # logging's numeric levels
        n = int(text)
        return "error" if n >= 40 else "warning" if n >= 30 else "info" if n >= 20 else "debug"
    return "warning" if text == "warn" else text


class LogPanel(QtWidgets.QPlainTextEdit):
    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("log_panel")
        self.setReadOnly(True)
        self.setMaximumBlockCount(MAX_LINES)
        self.setStyleSheet("font-family: monospace; font-size: 9pt;")
        self._seen: set = set()
        self._order: deque = deque()
        self.lines: deque[str] = deque(maxlen=MAX_LINES)  # plain text of what is shown

    def _append(self, t: float, level, source: str, text: str) -> None:
        lvl = _level(level)
        line = f"{fmt.utc_time(t, 1)} {lvl.upper():7s} {source}: {text}"
        self.lines.append(line)
        colour = LEVEL_COLOURS.get(lvl, "#d0d0d0")
        self.appendHtml(f'<span style="color:{colour}">{html.escape(line)}</span>')

    def add(self, level: str, source: str, text: str, t: float | None = None) -> None:
        """A message of the console itself (joystick lost, a command refused ...)."""
        self._append(time.time() if t is None else t, level, source, text)

    def update_snapshot(self, snapshot) -> None:
        for entry in getattr(snapshot, "log", ()) or ():
            key = (entry.t, str(entry.level), entry.source, entry.text)
            if key in self._seen:
                continue
            self._seen.add(key)
            self._order.append(key)
            if len(self._order) > 4 * MAX_LINES:  # forget keys the back end no longer sends
                self._seen.discard(self._order.popleft())
            self._append(entry.t, entry.level, entry.source, entry.text)
