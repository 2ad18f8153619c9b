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
#: Reader labels with the unit, for table headers and prose.
QUANTITY_LABELS = {
    "latitude_ft": "Latitude (ft)",
    "longitude_ft": "Longitude (ft)",
    "altitude_ft": "Altitude (ft)",
    "east_vel_fps": "East velocity (ft/s)",
    "north_vel_fps": "North velocity (ft/s)",
    "up_vel_fps": "Up velocity (ft/s)",
    "east_tilt_arcsec": "East tilt (arcsec)",
    "north_tilt_arcsec": "North tilt (arcsec)",
    "azimuth_arcsec": "Azimuth (arcsec)",
}
#: Name and unit apart (prose: "east velocity, ft/s").
QUANTITY_UNITS = {q: QUANTITY_LABELS[q].rsplit(" (", 1)[1].rstrip(")") for q in QUANTITIES}
QUANTITY_NAMES = {q: QUANTITY_LABELS[q].rsplit(" (", 1)[0] for q in QUANTITIES}


def load_thesis_table(printed: bool = False) -> pd.DataFrame:
    """The thesis' Table 5.8 (all filters and CIRIS), indexed by filter name.

    ``printed=True`` gives every entry as the text the thesis prints ("0.015", "14.00"; "" where
    it prints nothing), for showing its numbers exactly as they are.
    """
    if printed:
        t = pd.read_csv(DATA / "thesis" / "table_5_8.csv", comment="#", dtype=str, keep_default_na=False)
    else:
        t = pd.read_csv(DATA / "thesis" / "table_5_8.csv", comment="#")
    return t.set_index("filter")
