"""Colours the panels share, so a station or a track has one colour in every view."""
from __future__ import annotations

import zlib

# Distinguishable on a dark background and for the common colour-vision deficiencies
# (Okabe-Ito order, without black).
STATION_COLOURS = ("#56B4E9", "#E69F00", "#009E73", "#F0E442", "#CC79A7", "#0072B2", "#D55E00", "#999999")
TRACK_COLOURS = ("#FF5555", "#FFAA00", "#55FF55", "#55FFFF", "#FF55FF", "#FFFF55", "#AAAAFF", "#FFFFFF")

DEVICE_STATE_COLOURS = {"ok": "#2e7d32", "stale": "#f9a825", "failed": "#c62828", "absent": "#757575"}
LINK_STATE_COLOURS = {"up": "#2e7d32", "lost": "#c62828", "never": "#757575"}

CONTROLLED_BORDER = "#FFD400"  # the station the joystick and keys drive
TILE_BORDER = "#404040"
DOWN_GREY = (70, 70, 70)


def station_colour(station_ids: list[str] | tuple[str, ...], station_id: str) -> str:
    """Colour of a station by its place in the deployment (stable across runs)."""
    try:
        index = list(station_ids).index(station_id)
    except ValueError:
        index = zlib.crc32(station_id.encode())
    return STATION_COLOURS[index % len(STATION_COLOURS)]


def track_colour(track_id: str) -> str:
    """Colour of a track from its id (the same id keeps its colour)."""
    return TRACK_COLOURS[zlib.crc32(str(track_id).encode()) % len(TRACK_COLOURS)]
