"""Screenshots of the console window and of each panel (user guide, reports)."""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtWidgets


def save_screenshots(window, directory: str | Path, prefix: str = "console_") -> list[Path]:
    """Grab the whole window and every panel into ``<directory>/<prefix><name>.png``.

    Returns the files written: ``window``, ``streams``, one per dock (``map``, ``altitude``,
    ``station``, ``tracks``, ``log``) that is visible.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    window.refresh_all()
    QtWidgets.QApplication.processEvents()
    shots = {"window": window, "streams": window.streams}
    for name, dock in window.docks.items():
        if dock.isVisible():
            shots[name] = dock.widget()
    on_top = [d for d in window.docks.values() if d.isVisible() and not d.widget().visibleRegion().isEmpty()]
    written = []
    for name, widget in shots.items():
        # A tabified dock that is not on top has no size; raise it for the picture.
        dock = window.docks.get(name)
        if dock is not None and widget.visibleRegion().isEmpty():
            dock.raise_()
            QtWidgets.QApplication.processEvents()
        path = directory / f"{prefix}{name}.png"
        if not widget.grab().save(str(path)):
            raise OSError(f"could not write the screenshot {path}")
        written.append(path)
    for dock in on_top:  # leave the operator's tabs as they were
        dock.raise_()
    return written
