"""HDL-64E data packets, as the sensor sends them (its manual's format).

A packet is 1206 bytes: 12 firing blocks of 100 bytes, then a 4-byte timestamp (microseconds
past the hour, little-endian) and two status bytes. A block is a 2-byte id (0xEEFF: the
upper block, lasers 0-31; 0xDDFF: the lower block, lasers 32-63), the head's rotation in
0.01 degree units (2 bytes), and 32 returns of 3 bytes: the distance in units of the
calibration's distance resolution (2 mm; 0 = no return) and the intensity. The HDL-64E fires
its upper and lower blocks together, so a packet holds 6 firings (columns) of 64 lasers.
"""

from __future__ import annotations

import numpy as np

BLOCKS_PER_PACKET = 12
COLUMNS_PER_PACKET = BLOCKS_PER_PACKET // 2
PACKET_SIZE = 1206
UPPER_BLOCK, LOWER_BLOCK = 0xEEFF, 0xDDFF
RETURN_MODE_STRONGEST = 0x37
_RETURN = np.dtype([("distance", "<u2"), ("intensity", "u1")])


def n_packets(n_columns: int) -> int:
    """Packets a sweep of ``n_columns`` firings takes (the last one padded)."""
    return -(-n_columns // COLUMNS_PER_PACKET)


def encode_packets(rotation: np.ndarray, distance: np.ndarray, intensity: np.ndarray,
                   time_us: np.ndarray) -> np.ndarray:
    """(n_packets, 1206) uint8 packets of one sweep.

    rotation: (n_columns,) head rotation of each firing, 0.01 degree units; distance:
    (n_columns, 64) raw distances by laser id (0 = no return); intensity: (n_columns, 64)
    0-255; time_us: (n_packets,) the sensor's timestamp of each packet, microseconds past
    the hour. Padding firings of the last packet continue the rotation and return nothing.
    """
    n_col, n_lasers = distance.shape
    if n_lasers != 2 * 32:
        raise ValueError(f"an HDL-64E packet holds 64 lasers per firing, got {n_lasers}")
    n_pk = n_packets(n_col)
    if rotation.shape != (n_col,) or intensity.shape != distance.shape or time_us.shape != (n_pk,):
        raise ValueError(f"shapes do not agree: rotation {rotation.shape}, distance "
                         f"{distance.shape}, intensity {intensity.shape}, time_us {time_us.shape}")
    cols = n_pk * COLUMNS_PER_PACKET
    step = (rotation[-1] - rotation[-2]) % 36000 if n_col > 1 else 0
    rot = np.empty(cols, np.int64)
    rot[:n_col] = rotation
    rot[n_col:] = (rotation[-1] + step * np.arange(1, cols - n_col + 1)) % 36000
    dist = np.zeros((cols, n_lasers), np.uint16)
    dist[:n_col] = distance
    inten = np.zeros((cols, n_lasers), np.uint8)
    inten[:n_col] = intensity
    blocks = np.zeros((cols, 2, 100), np.uint8)  # (firing, upper/lower, bytes)
    for half, block_id in ((0, UPPER_BLOCK), (1, LOWER_BLOCK)):
        lasers = slice(32 * half, 32 * (half + 1))
        blocks[:, half, 0:2] = np.array([block_id], "<u2").view(np.uint8)
        blocks[:, half, 2:4] = rot.astype("<u2").view(np.uint8).reshape(cols, 2)
        returns = np.empty((cols, 32), _RETURN)
        returns["distance"], returns["intensity"] = dist[:, lasers], inten[:, lasers]
        blocks[:, half, 4:] = returns.view(np.uint8).reshape(cols, 96)
    out = np.zeros((n_pk, PACKET_SIZE), np.uint8)
    out[:, :1200] = blocks.reshape(n_pk, 1200)
    out[:, 1200:1204] = time_us.astype("<u4").view(np.uint8).reshape(n_pk, 4)
    out[:, 1204] = RETURN_MODE_STRONGEST
    return out
