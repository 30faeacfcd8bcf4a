"""Entry points for ``ols console`` and ``ols demo``: open the window on a running back end.

The caller owns the overview back end (starts it before, closes it after); the console
only reads snapshots and sends commands.
"""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from ols_app.config.deployment import Deployment, load_deployment
from ols_app.ui.app import display_problem, make_app

EXIT_OK = 0
EXIT_NO_DISPLAY = 2


def open_deployment(path: str | os.PathLike) -> Deployment | None:
    """Load a deployment for the console. A malformed file is a dialog naming the key
    (and the same sentence on stderr), then None. Without a display the ConfigError is
    raised as it is (the command line prints it)."""
    if display_problem():
        return load_deployment(path)
    from ols_app.errors import ConfigError
    from ols_app.ui.dialogs import config_error_box

    try:
        return load_deployment(path)
    except ConfigError as exc:
        print(f"ols console: {exc}", file=sys.stderr)
        make_app()
        config_error_box(exc).exec()
        return None


def run_console(overview, *, settings=None, joystick="auto", duration_s: float | None = None,
                screenshot_dir: str | Path | None = None, argv=None) -> int:
    """Show the console on `overview` until the operator closes it; returns the exit code.

    `settings`: a QSettings for the layout (default: organisation 'OLS', application
    'console'); `joystick`: "auto", a Joystick or None; `duration_s`: close by itself
    after that many seconds (demos, benchmarks); `screenshot_dir`: save screenshots of the
    window and panels there just before closing (needs `duration_s`, default 10 s).
    Without a display it prints how to run offscreen and returns 2 before Qt is touched.
    """
    problem = display_problem()
    if problem:
        print(f"ols: {problem}", file=sys.stderr)
        return EXIT_NO_DISPLAY
    from PySide6 import QtCore

    from ols_app.ui.main_window import MainWindow

    app = make_app(argv)
    window = MainWindow(overview, settings=settings, joystick=joystick)
    window.show()
    if screenshot_dir is not None and duration_s is None:
        duration_s = 10.0
    if duration_s is not None:
        def finish() -> None:  # one callback: screenshots strictly before the close
            if screenshot_dir is not None:
                from ols_app.ui.screenshots import save_screenshots

                try:
                    for path in save_screenshots(window, screenshot_dir):
                        print(f"ols: screenshot {path}", file=sys.stderr)
                except OSError as exc:
                    print(f"ols: screenshots not saved: {exc}", file=sys.stderr)
            window.close()

        QtCore.QTimer.singleShot(max(1, int(duration_s * 1000)), finish)

    # Ctrl+C in the terminal closes the window cleanly (the timer lets Python see the signal).
    previous = signal.signal(signal.SIGINT, lambda *_: window.close())
    wake = QtCore.QTimer()
    wake.timeout.connect(lambda: None)
    wake.start(200)
    try:
        code = app.exec()
    finally:
        wake.stop()
        signal.signal(signal.SIGINT, previous)
        if window.isVisible():
            window.close()
    return int(code)
