"""Keyboard and joystick rate control of the controlled station's pan-tilt unit and zoom.

Keys map to rates through :func:`ols_app.devices.keyboard.rates_for` (Right = pan
clockwise, Up = tilt up, Shift fast, Ctrl/Alt fine); the joystick through
:class:`ols_app.devices.joystick.Joystick`, polled from a QTimer on the main thread (SDL
wants its events pumped there). Held keys win over the stick. Space halts from anywhere
in the application (a QShortcut with application context). Rates are sent when they
change and repeated every :data:`KEEPALIVE_S` while non-zero, so a station that stops a
manual slew without fresh rates (a dead-man timeout) keeps moving only while the operator
holds a key. Releasing every key, losing focus or the joystick sends zero rates.
"""
from __future__ import annotations

import math
import time

from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.devices.joystick import Joystick, JoystickMapping, JoystickState
from ols_app.devices.keyboard import DEFAULT_MAPPING, KeyboardMapping, rates_for
from ols_app.errors import OlsError

KEEPALIVE_S = 0.25  # resend non-zero rates this often while held
POLL_HZ = 50.0  # joystick polling and zoom integration
ZOOM_SEND_S = 0.1  # zoom position updates while a zoom key/button is held
RATE_EPS = 1e-4  # rad/s: smaller changes of a stick's rate are not worth a message

_KEY_NAMES = {
    QtCore.Qt.Key.Key_Left: "Left",
    QtCore.Qt.Key.Key_Right: "Right",
    QtCore.Qt.Key.Key_Up: "Up",
    QtCore.Qt.Key.Key_Down: "Down",
    QtCore.Qt.Key.Key_Plus: "Plus",
    QtCore.Qt.Key.Key_Equal: "Plus",  # '+' without Shift on most layouts
    QtCore.Qt.Key.Key_Minus: "Minus",
}
_MODIFIER_KEYS = {
    QtCore.Qt.Key.Key_Shift: "Shift",
    QtCore.Qt.Key.Key_Control: "Ctrl",
    QtCore.Qt.Key.Key_Alt: "Alt",
}


def modifier_names(modifiers: QtCore.Qt.KeyboardModifier) -> set[str]:
    """Qt modifier flags -> the keyboard mapping's modifier names."""
    names = set()
    if modifiers & QtCore.Qt.KeyboardModifier.ShiftModifier:
        names.add("Shift")
    if modifiers & QtCore.Qt.KeyboardModifier.ControlModifier:
        names.add("Ctrl")
    if modifiers & QtCore.Qt.KeyboardModifier.AltModifier:
        names.add("Alt")
    return names


def _text_entry(widget: QtWidgets.QWidget | None) -> bool:
    """Widgets where arrow keys edit text and must not steer the PTU."""
    if isinstance(widget, (QtWidgets.QLineEdit, QtWidgets.QAbstractSpinBox)):
        return True
    if isinstance(widget, (QtWidgets.QPlainTextEdit, QtWidgets.QTextEdit)):
        return not widget.isReadOnly()
    return False


class RateControl(QtCore.QObject):
    """Turns keys and the stick into ``overview.set_rates`` / ``halt`` / ``zoom`` calls.

    `joystick`: a Joystick, ``"auto"`` (open one if pygame is there; a missing pygame is a
    message, not an error) or None (keyboard only).
    """

    message = QtCore.Signal(str, str)  # level, text
    joystick_status = QtCore.Signal(str, bool)  # text, warning

    def __init__(self, overview, window: QtWidgets.QWidget, joystick: Joystick | str | None = "auto",
                 max_rate: float | None = None, keyboard: KeyboardMapping = DEFAULT_MAPPING,
                 poll_hz: float = POLL_HZ):
        super().__init__(window)
        self.overview = overview
        self.window = window
        self.keyboard = keyboard
        self.station: str | None = None
        self._keys: set[str] = set()
        self._mods: set[str] = set()
        self._sent: tuple[str | None, float, float] = (None, 0.0, 0.0)
        self._sent_at = 0.0
        self._zoom_position: float | None = None  # normalised, from the station's status
        self._zoom_sent_at = 0.0
        self._zooming = False
        self._last_tick = time.monotonic()
        self._warned_no_station = False

        self.joystick: Joystick | None = None
        if joystick == "auto":
            joystick = self._open_joystick()
        self.joystick = joystick if isinstance(joystick, Joystick) else None
        mapping = self.joystick.mapping if self.joystick is not None else JoystickMapping()
        self.max_rate = float(max_rate) if max_rate is not None else mapping.max_rate
        self.joystick_name: str | None = None

        app = QtWidgets.QApplication.instance()
        app.installEventFilter(self)
        self.halt_shortcut = QtGui.QShortcut(QtGui.QKeySequence(QtCore.Qt.Key.Key_Space), window)
        self.halt_shortcut.setContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
        self.halt_shortcut.activated.connect(self.halt)

        self.timer = QtCore.QTimer(self)
        self.timer.setInterval(max(1, round(1000.0 / poll_hz)))
        self.timer.timeout.connect(self._tick)
        self.timer.start()

    def _open_joystick(self) -> Joystick | None:
        try:
            return Joystick()
        except OlsError as exc:
            QtCore.QTimer.singleShot(0, lambda: self._say("warning", f"joystick unavailable ({exc}); keyboard only"))
            QtCore.QTimer.singleShot(0, lambda: self.joystick_status.emit("joystick: unavailable", True))
            return None

    def close(self) -> None:
        """Stop polling, send zero rates, release the joystick."""
        self.timer.stop()
        app = QtWidgets.QApplication.instance()
        if app is not None:
            app.removeEventFilter(self)
        self._keys.clear()
        self._send_rates(0.0, 0.0, force=self._sent[1:] != (0.0, 0.0))
        if self.joystick is not None:
            self.joystick.close()
            self.joystick = None

    def _say(self, level: str, text: str) -> None:
        self.message.emit(level, text)

    # ------------------------------------------------------------------ station
    def set_station(self, station_id: str | None) -> None:
        """Drive another station; the one left behind gets zero rates first.

        Keys held across the switch are forgotten: the new station moves only on a fresh press.
        """
        if station_id == self.station:
            return
        self._keys.clear()
        old, pan, tilt = self._sent
        if old is not None and (pan or tilt):
            self._call(self.overview.set_rates, old, 0.0, 0.0)
        self._sent = (station_id, 0.0, 0.0)
        self.station = station_id
        self._zoom_position = None
        self._warned_no_station = False

    def set_zoom_position(self, position: float | None) -> None:
        """The controlled station's zoom (0 wide .. 1 tele) as it reports it; None = no zoom."""
        if not self._zooming:
            self._zoom_position = position

    # ------------------------------------------------------------------ commands
    def _call(self, fn, *args) -> bool:
        try:
            fn(*args)
            return True
        except OlsError as exc:
            self._say("error", str(exc))
            return False

    def halt(self) -> None:
        """Stop the controlled station now (Space, the halt button, the stick's halt button)."""
        self._keys.clear()
        if self.station is None:
            self._say("warning", "halt: no station is controlled (click a stream tile)")
            return
        self._sent = (self.station, 0.0, 0.0)
        self._sent_at = time.monotonic()
        self._call(self.overview.halt, self.station)  # the back end logs it

    def _send_rates(self, pan: float, tilt: float, force: bool = False) -> None:
        station = self.station
        if station is None:
            if (pan or tilt) and not self._warned_no_station:
                self._warned_no_station = True
                self._say("warning", "no station is controlled: click a stream tile first")
            return
        now = time.monotonic()
        _, last_pan, last_tilt = self._sent
        changed = abs(pan - last_pan) > RATE_EPS or abs(tilt - last_tilt) > RATE_EPS \
            or ((pan == 0.0 and tilt == 0.0) and (last_pan != 0.0 or last_tilt != 0.0))
        keepalive = (pan or tilt) and now - self._sent_at >= KEEPALIVE_S
        if changed or keepalive or force:
            self._sent = (station, pan, tilt)
            self._sent_at = now
            self._call(self.overview.set_rates, station, pan, tilt)

    # ------------------------------------------------------------------ keyboard
    def eventFilter(self, obj: QtCore.QObject, event: QtCore.QEvent) -> bool:  # noqa: N802
        etype = event.type()
        if etype in (QtCore.QEvent.Type.KeyPress, QtCore.QEvent.Type.KeyRelease):
            if not isinstance(obj, QtWidgets.QWidget) or not self._ours(obj) or _text_entry(obj):
                return False
            return self._key_event(event, etype == QtCore.QEvent.Type.KeyPress)
        if etype == QtCore.QEvent.Type.WindowDeactivate and obj is self.window:
            self.release_all()  # key releases will not reach us any more
        return False

    def _ours(self, widget: QtWidgets.QWidget) -> bool:
        """In the console window or one of its floating docks."""
        top = widget.window()
        return top is self.window or (isinstance(top, QtWidgets.QDockWidget) and top.parentWidget() is self.window)

    def _key_event(self, event: QtGui.QKeyEvent, pressed: bool) -> bool:
        key = event.key()
        if key in _MODIFIER_KEYS:
            name = _MODIFIER_KEYS[key]
            (self._mods.add if pressed else self._mods.discard)(name)
            if self._keys:
                self._apply_keys()
            return False
        name = _KEY_NAMES.get(key)
        if name is None:
            return False
        if event.isAutoRepeat():
            return True  # held keys are state; repeats change nothing
        self._mods = modifier_names(event.modifiers())
        (self._keys.add if pressed else self._keys.discard)(name)
        self._apply_keys()
        return True

    def release_all(self) -> None:
        had = bool(self._keys)
        self._keys.clear()
        self._mods.clear()
        if had:
            self._apply_keys()

    def keyboard_rates(self):
        return rates_for(self._keys, self._mods, self.max_rate, self.keyboard)

    def _apply_keys(self) -> None:
        rates = self.keyboard_rates()
        if any(k in self._keys for k in ("Left", "Right", "Up", "Down")) or not self._stick_active():
            self._send_rates(rates.pan_rate, rates.tilt_rate)

    # ------------------------------------------------------------------ joystick + periodic
    def _stick_active(self) -> bool:
        return self.joystick is not None and self.joystick.connected

    def _poll_joystick(self) -> JoystickState | None:
        if self.joystick is None:
            return None
        try:
            state = self.joystick.poll()
        except OlsError as exc:
            self._say("error", f"joystick: {exc}; keyboard only")
            self.joystick_status.emit("joystick: failed", True)
            self.joystick = None
            return None
        for ev in state.events:
            lost = ev.kind == "disconnected"
            self._say("warning" if lost else "info", ev.message + ("; keyboard still works" if lost else ""))
            self.joystick_status.emit(f"joystick: {'lost' if lost else ev.name}", lost)
            self.joystick_name = None if lost else ev.name
            if lost and not self._keys:
                self._send_rates(0.0, 0.0)
        return state

    def _tick(self) -> None:
        now = time.monotonic()
        dt = min(0.2, now - self._last_tick)
        self._last_tick = now
        state = self._poll_joystick()
        if state is not None and state.connected:
            if "halt" in state.pressed:
                self.halt()
                return
            if "halt" in state.buttons:
                return  # held: no rates until it is released
            if "track" in state.pressed and self.station is not None:
                self._call(self.overview.set_mode, self.station, "track")
        keys = self.keyboard_rates()
        steering_keys = any(k in self._keys for k in ("Left", "Right", "Up", "Down"))
        if steering_keys:
            self._send_rates(keys.pan_rate, keys.tilt_rate)  # keepalive while held
        elif state is not None and state.connected:
            self._send_rates(state.pan_rate, state.tilt_rate)
        zoom_rate = keys.zoom_rate if ("Plus" in self._keys or "Minus" in self._keys) else \
            (state.zoom_rate if state is not None and state.connected else 0.0)
        self._integrate_zoom(zoom_rate, dt, now)

    def _integrate_zoom(self, rate: float, dt: float, now: float) -> None:
        if rate == 0.0 or self.station is None:
            if self._zooming:
                self._zooming = False
                self._send_zoom(now)
            return
        if self._zoom_position is None:
            if not self._zooming:
                self._zooming = True
                self._say("warning", f"{self.station} reports no zoom lens")
            return
        self._zooming = True
        self._zoom_position = min(1.0, max(0.0, self._zoom_position + rate * dt))
        if now - self._zoom_sent_at >= ZOOM_SEND_S:
            self._send_zoom(now)

    def _send_zoom(self, now: float) -> None:
        if self.station is None or self._zoom_position is None or not math.isfinite(self._zoom_position):
            return
        self._zoom_sent_at = now
        self._call(self.overview.zoom, self.station, self._zoom_position)
