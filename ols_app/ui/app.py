"""The Qt application: display check first, then one QApplication with pyqtgraph configured.

Without a display and without ``QT_QPA_PLATFORM`` Qt's platform plugin aborts the whole
process (SIGABRT, no Python exception). On Linux the check looks for ``DISPLAY`` or
``WAYLAND_DISPLAY`` before Qt is touched and turns their absence into a sentence.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence

from ols_app.errors import OlsError

NO_DISPLAY_MESSAGE = "no display: set QT_QPA_PLATFORM=offscreen or run under xvfb-run"
APPLICATION_NAME = "OLS console"
ORGANISATION = "OLS"


class NoDisplayError(OlsError):
    """There is no display for Qt to open a window on."""


def display_problem(env: Mapping[str, str] | None = None, platform: str | None = None) -> str | None:
    """Why Qt could not open a window here, or None when it can.

    `env` defaults to ``os.environ`` and `platform` to ``sys.platform``. Only Linux and the
    BSDs need a display server; macOS and Windows always have their own platform plugin.
    """
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if env.get("QT_QPA_PLATFORM"):
        return None  # offscreen, minimal, vnc, xcb, wayland ... chosen explicitly
    if not (platform.startswith("linux") or "bsd" in platform):
        return None
    if env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"):
        return None
    return NO_DISPLAY_MESSAGE


def check_display() -> None:
    """Raise NoDisplayError with :data:`NO_DISPLAY_MESSAGE` when Qt would abort."""
    problem = display_problem()
    if problem:
        raise NoDisplayError(problem)


def make_app(argv: Sequence[str] | None = None):
    """The process's QApplication (the existing one if there is one), pyqtgraph configured.

    Raises NoDisplayError instead of letting Qt abort when there is no display.
    """
    from PySide6 import QtWidgets  # Qt is imported only after the display check

    app = QtWidgets.QApplication.instance()
    if app is None:
        check_display()
        app = QtWidgets.QApplication(list(argv) if argv is not None else [sys.argv[0] if sys.argv else "ols"])
    app.setApplicationName(APPLICATION_NAME)
    app.setOrganizationName(ORGANISATION)
    apply_dark_theme(app)
    configure_pyqtgraph()
    return app


def apply_dark_theme(app) -> None:
    """Fusion with a dark palette: the streams and the map are dark, the frame around them too
    (an operator at night keeps the eyes adapted)."""
    from PySide6 import QtGui

    app.setStyle("Fusion")
    p = QtGui.QPalette()
    role, colour = QtGui.QPalette.ColorRole, QtGui.QColor
    for r, c in ((role.Window, "#2b2b2b"), (role.WindowText, "#e0e0e0"), (role.Base, "#1e1e1e"),
                 (role.AlternateBase, "#262626"), (role.ToolTipBase, "#3a3a3a"), (role.ToolTipText, "#e0e0e0"),
                 (role.Text, "#e0e0e0"), (role.Button, "#3a3a3a"), (role.ButtonText, "#e0e0e0"),
                 (role.BrightText, "#ff5252"), (role.Highlight, "#1e5aa8"), (role.HighlightedText, "#ffffff"),
                 (role.Link, "#64b5f6"), (role.PlaceholderText, "#8a8a8a")):
        p.setColor(r, colour(c))
    for r in (role.WindowText, role.Text, role.ButtonText):
        p.setColor(QtGui.QPalette.ColorGroup.Disabled, r, colour("#7a7a7a"))
    app.setPalette(p)


def configure_pyqtgraph() -> None:
    """Images are numpy arrays indexed [row, column] (OpenCV's order), drawn with antialiasing."""
    import pyqtgraph as pg

    pg.setConfigOptions(imageAxisOrder="row-major", antialias=True, background="k", foreground="#d0d0d0")
