"""Dialogs: a malformed deployment file, errors of commands, export and recording paths.

A ConfigError's text already names the file, the key and what was expected; the dialog
shows exactly that sentence instead of a traceback (see ``console.open_deployment``).
"""
from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtWidgets

EXPORT_FORMATS = {  # format -> (menu text, file dialog filter, suffix)
    "geojson": ("GeoJSON", "GeoJSON (*.geojson *.json)", ".geojson"),
    "kml": ("KML", "KML (*.kml)", ".kml"),
    "csv": ("CSV", "CSV (*.csv)", ".csv"),
}
CONFIG_ERROR_TITLE = "The deployment file is not valid"


def config_error_box(error: Exception, parent: QtWidgets.QWidget | None = None) -> QtWidgets.QMessageBox:
    """A critical message box carrying the ConfigError's sentence (not yet shown)."""
    box = QtWidgets.QMessageBox(parent)
    box.setObjectName("config_error_box")
    box.setIcon(QtWidgets.QMessageBox.Icon.Critical)
    box.setWindowTitle(CONFIG_ERROR_TITLE)
    box.setText(CONFIG_ERROR_TITLE)
    box.setInformativeText(str(error))
    box.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
    box.setStandardButtons(QtWidgets.QMessageBox.StandardButton.Close)
    return box


def error_box(parent: QtWidgets.QWidget | None, title: str, text: str) -> QtWidgets.QMessageBox:
    """A warning that blocks nothing: the console keeps refreshing and Space still halts
    (a modal box would take the halt shortcut away from the operator)."""
    box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Icon.Warning, title, text,
                                QtWidgets.QMessageBox.StandardButton.Ok, parent)
    box.setObjectName("error_box")
    box.setWindowModality(QtCore.Qt.WindowModality.NonModal)
    box.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose)
    box.show()
    return box


def ask_export_path(parent: QtWidgets.QWidget | None, fmt: str, directory: str = "") -> Path | None:
    """Ask where to write an export of `fmt`; the suffix is added when the operator leaves it out."""
    name, filt, suffix = EXPORT_FORMATS[fmt]
    path, _ = QtWidgets.QFileDialog.getSaveFileName(parent, f"Export tracks as {name}",
                                                    str(Path(directory) / f"tracks{suffix}"), filt)
    if not path:
        return None
    p = Path(path)
    return p if p.suffix else p.with_suffix(suffix)


def ask_record_dir(parent: QtWidgets.QWidget | None, directory: str = "") -> Path | None:
    """Ask for the directory a recording goes into."""
    path = QtWidgets.QFileDialog.getExistingDirectory(parent, "Record into directory", directory)
    return Path(path) if path else None
