"""Drawing helpers shared by the toolkit's pictures (cv2, BGR images)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from offroad_data.errors import OffroadDataError


def colorize(height: np.ndarray, lo: float, hi: float, valid: np.ndarray | None = None
             ) -> np.ndarray:
    """Viridis colours with a light hillshade; invalid cells black."""
    z = np.nan_to_num(height, nan=lo)
    t = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS).astype(np.float32)
    gy, gx = np.gradient(z)
    shade = np.clip(1.0 - 3.0 * (gx - gy), 0.55, 1.25)
    img = np.clip(img * shade[..., None], 0, 255).astype(np.uint8)
    if valid is not None:
        img[~valid] = 0
    return img


def scale_bar(img: np.ndarray, metres_per_px: float, length_m: float = 10.0) -> None:
    """A white bar of ``length_m`` metres in the bottom left corner, labelled."""
    px = int(round(length_m / metres_per_px))
    h = img.shape[0]
    cv2.rectangle(img, (10, h - 24), (10 + px, h - 18), (255, 255, 255), -1)
    cv2.putText(img, f"{length_m:.0f} m", (14 + px, h - 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1, cv2.LINE_AA)


def write_png(png: str | Path, img: np.ndarray) -> Path:
    """Write the picture; a folder that does not exist or a bad name is an error naming it."""
    png = Path(png)
    if not cv2.imwrite(str(png), img):
        raise OffroadDataError(f"cannot write picture {png}")
    return png
