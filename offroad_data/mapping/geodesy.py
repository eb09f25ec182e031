"""WGS-84 <-> local ENU conversions (pymap3d), vectorised over points."""

from __future__ import annotations

import numpy as np
import pymap3d


def enu_to_geodetic(enu: np.ndarray, lat0: float, lon0: float, alt0: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) east/north/up metres around the datum -> latitude, longitude (deg), altitude (m)."""
    enu = np.asarray(enu, dtype=np.float64)
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], lat0, lon0, alt0)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def geodetic_to_enu(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray, lat0: float,
                    lon0: float, alt0: float) -> np.ndarray:
    """Latitude, longitude (deg), altitude (m) -> (N, 3) east/north/up metres around the datum."""
    e, n, u = pymap3d.geodetic2enu(np.asarray(lat, dtype=np.float64),
                                   np.asarray(lon, dtype=np.float64),
                                   np.asarray(alt, dtype=np.float64), lat0, lon0, alt0)
    return np.stack([np.asarray(e), np.asarray(n), np.asarray(u)], axis=-1)
