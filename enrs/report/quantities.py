"""The nine output quantities of Tables 5.1-5.8 (names, reader labels) and the thesis' Table 5.8."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

DATA = Path(__file__).resolve().parents[2] / "data"

#: The nine output quantities of Tables 5.1-5.8, in the thesis' column order (thesis units).
QUANTITIES = (
    "latitude_ft",
    "longitude_ft",
    "altitude_ft",
    "east_vel_fps",
    "north_vel_fps",
    "up_vel_fps",
    "east_tilt_arcsec",
    "north_tilt_arcsec",
    "azimuth_arcsec",
)
QUANTITY_LABELS = {
    "latitude_ft": "Latitude (ft)",
    "longitude_ft": "Longitude (ft)",
    "altitude_ft": "Altitude (ft)",
    "east_vel_fps": "East vel (ft/s)",
    "north_vel_fps": "North vel (ft/s)",
    "up_vel_fps": "Up vel (ft/s)",
    "east_tilt_arcsec": "East tilt (arcsec)",
    "north_tilt_arcsec": "North tilt (arcsec)",
    "azimuth_arcsec": "Azimuth (arcsec)",
}


def load_thesis_table() -> pd.DataFrame:
    """The thesis' Table 5.8 (all filters and CIRIS), indexed by filter name."""
    t = pd.read_csv(DATA / "thesis" / "table_5_8.csv", comment="#")
    return t.set_index("filter")
