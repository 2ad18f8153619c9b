"""RRS ground transponders: six surveyed sites (data/transponders.csv), line of sight, range.

The thesis' RRS (sec. 3.3.2, Table A.5) ranges to six ground transponders whose survey is
not public; data/transponders.csv holds six representative sites around the White Sands /
Holloman range (the file says where each comes from). Site heights are terrain elevation
above MSL taken as ellipsoidal height, like the Holloman field elevation of the profiles.

Visibility of the aircraft from a site (assumptions, docs/notes/scenario.md):

* line of sight over the WGS-84 ellipsoid, terrain-free: the aircraft's elevation angle above
  the site's ellipsoid-tangent horizontal must be at least ``MASK_DEG`` = 0 deg (the site
  antenna sees down to its own horizon, which includes the Earth-curvature drop);
* slant range at most ``MAX_RANGE_NMI`` = 150 nmi (a representative RRS interrogation range;
  the thesis gives none).
"""

from __future__ import annotations

import csv
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from enrs.scenario import earth

__all__ = ["TRANSPONDERS_CSV", "MASK_DEG", "MAX_RANGE_NMI", "Site", "Transponders", "load_transponders"]

TRANSPONDERS_CSV = Path(__file__).resolve().parents[2] / "data" / "transponders.csv"
MASK_DEG = 0.0
MAX_RANGE_NMI = 150.0


@dataclass(frozen=True)
class Site:
    """One transponder site (lat, lon in rad, h in ft above the ellipsoid)."""

    id: str
    name: str
    lat: float
    lon: float
    h: float
    note: str = ""

    @property
    def r_ecef(self) -> np.ndarray:
        """ECEF position, ft."""
        return earth.geodetic_to_ecef(self.lat, self.lon, self.h)


@dataclass(frozen=True)
class Transponders:
    """The six sites and the visibility rule."""

    sites: tuple[Site, ...]
    mask_deg: float = MASK_DEG
    max_range_nmi: float = MAX_RANGE_NMI

    def __post_init__(self) -> None:
        if not -10.0 <= self.mask_deg < 90.0:
            raise ValueError(f"transponder mask_deg must be in [-10, 90), got {self.mask_deg!r}")
        if not self.max_range_nmi > 0:
            raise ValueError(f"max_range_nmi must be positive, got {self.max_range_nmi!r}")

    def __len__(self) -> int:
        return len(self.sites)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(s.id for s in self.sites)

    @property
    def r_ecef(self) -> np.ndarray:
        """(6, 3) ECEF site positions, ft."""
        return np.stack([s.r_ecef for s in self.sites])

    def elevation(self, r_user) -> np.ndarray:
        """Elevation (rad) of the user(s) ``r_user`` (..., 3) above each site's horizontal: (..., 6)."""
        d = np.asarray(r_user, dtype=float)[..., None, :] - self.r_ecef  # (..., 6, 3)
        up = np.stack([earth.C_ne(s.lat, s.lon)[:, 2] for s in self.sites])  # (6, 3)
        vert = np.sum(d * up, -1)
        horiz = np.linalg.norm(d - vert[..., None] * up, axis=-1)
        return np.arctan2(vert, horiz)

    def ranges(self, r_user) -> np.ndarray:
        """Slant ranges (ft) from each site to ``r_user`` (..., 3): (..., 6)."""
        return np.linalg.norm(np.asarray(r_user, dtype=float)[..., None, :] - self.r_ecef, axis=-1)

    def visible(self, r_user) -> np.ndarray:
        """Boolean (..., 6): line of sight above the mask and within the maximum range."""
        return (self.elevation(r_user) >= np.radians(self.mask_deg)) & (
            self.ranges(r_user) <= self.max_range_nmi * earth.FT_PER_NMI
        )


@functools.lru_cache(maxsize=4)
def load_transponders(path: str | None = None, mask_deg: float = MASK_DEG,
                      max_range_nmi: float = MAX_RANGE_NMI) -> Transponders:
    """Read the site table (default ``data/transponders.csv``)."""
    p = Path(path) if path else TRANSPONDERS_CSV
    with open(p) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    sites = []
    for i, row in enumerate(rows):
        try:
            lat, lon, h = float(row["lat_deg"]), float(row["lon_deg"]), float(row["h_ft"])
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{p.name}: bad row {i + 1} {row!r}: {exc}") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"{p.name}: row {i + 1} ({row.get('id')}) has bad coordinates {lat!r}, {lon!r}")
        sites.append(Site(row["id"], row["name"], np.radians(lat), np.radians(lon), h, row.get("note", "")))
    if len(sites) != 6:
        raise ValueError(f"{p.name}: expected 6 transponder sites (thesis Table A.5), got {len(sites)}")
    return Transponders(tuple(sites), mask_deg=float(mask_deg), max_range_nmi=float(max_range_nmi))
