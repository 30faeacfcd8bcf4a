"""The technicians' deployment wizards: stationing, rectification, intrinsic calibration.

:func:`add_wizard_menu` puts a *Wizards* menu on the console's main window; each entry
opens a wizard (non-modal: the console keeps refreshing and the halt key keeps working)
for the station the console controls, reached through the overview back end
(:class:`~ols_app.ui.wizards.access.OverviewStationAccess`). A wizard saves into the
deployment file the console was started with.
"""
from __future__ import annotations

from typing import Any

__all__ = ["add_wizard_menu", "open_wizard", "WIZARDS"]

#: Menu text -> (module, class) of each wizard.
WIZARDS = {
    "Stationing…": ("ols_app.ui.wizards.stationing", "StationingWizard"),
    "Rectification…": ("ols_app.ui.wizards.rectification", "RectificationWizard"),
    "Intrinsic calibration…": ("ols_app.ui.wizards.calibration", "CalibrationWizard"),
}


def open_wizard(main_window: Any, name: str, station_id: str | None = None) -> Any:
    """Open the wizard ``name`` (a key of :data:`WIZARDS`) for ``station_id`` (default: the
    controlled station) on the main window's overview back end; returns the wizard."""
    import importlib

    from ols_app.ui.wizards.access import OverviewStationAccess

    module, cls = WIZARDS[name]
    factory = getattr(importlib.import_module(module), cls)
    sid = station_id or main_window.controlled or main_window.station_ids[0]
    overview = main_window.overview
    access = OverviewStationAccess(overview, sid)
    kwargs: dict[str, Any] = {}
    if cls == "StationingWizard":
        kwargs["others"] = {s: OverviewStationAccess(overview, s) for s in main_window.station_ids if s != sid}
    wizard = factory(access, overview.deployment, parent=main_window, **kwargs)
    wizard.saved.connect(lambda path: main_window.log.add("info", "wizard", f"{sid}: {cls} saved into {path}"))
    main_window.wizards = [w for w in getattr(main_window, "wizards", []) if w.isVisible()] + [wizard]
    wizard.show()
    return wizard


def add_wizard_menu(main_window: Any) -> Any:
    """Add the *Wizards* menu to a :class:`ols_app.ui.main_window.MainWindow`; returns it."""
    menu = main_window.menuBar().addMenu("&Wizards")
    menu.setObjectName("wizards_menu")
    main_window.wizard_actions = {}
    for name in WIZARDS:
        action = menu.addAction(name)
        action.triggered.connect(lambda _checked=False, n=name: open_wizard(main_window, n))
        main_window.wizard_actions[name] = action
    main_window.wizard_menu = menu
    return menu
