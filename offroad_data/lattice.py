"""The kinematic lattice: orientations, actions, g(kappa, a) and the cell offset of each.

The single source of truth for the state space of planning (docs/architecture.md). Default: 8
orientations 45 degrees apart; orientation k points along (drow, dcol) = k * 45 degrees
counter-clockwise from (0, +1) as seen on the picture (row 0 at the top, so k = 2 points up,
drow = -1). Six actions: steer {-45, 0, +45} degrees x {forward, backward}. Action (steer s,
direction d) from orientation j leads to orientation g = j + s (s = +1 turns left,
counter-clockwise) and moves one step of d * dir(g), the new heading's direction: a car that
turns while it moves. The no-kinematics baseline is the same object with one orientation and
the 8 neighbour moves.

``Lattice.turning(radius_cells)`` is a lattice whose moves respect a minimum turning radius:
16 orientations along the integer directions (1, 0), (2, 1), (1, 1), (1, 2) and their
rotations, and three forward moves from each: straight one step along the orientation's
direction, or a turn to the neighbouring orientation on a smooth curve (a cubic Hermite
curve between the two headings) whose curvature nowhere exceeds 1 / radius, ending on the
cell nearest the end of a circular arc, the arc grown until the curve to that cell allows it
(at 18 cells, 4.5 m: turns end 8.6 or 12.4 cells away, and the tightest curvature reached
is that of a 22-24 cell radius). A move that covers several
cells *sweeps* the cells between its start and its end: ``swept[j][i]`` lists their offsets
(an 8-connected thin rasterisation of the curve), and the planners count their reward and
their visits like those of the states on the way (``offroad_irl.planning``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

LATTICE_VERSION = 1


def direction(k: int, m: int = 8) -> tuple[int, int]:
    """(drow, dcol) of orientation k of m, counter-clockwise from (0, +1) on the picture."""
    a = 2 * np.pi * k / m
    return int(round(-np.sin(a))), int(round(np.cos(a)))


@dataclass(frozen=True, eq=False)
class Lattice:
    """offsets[j, i] = (drow, dcol) of action i from orientation j; next_orientation[j, i]."""

    name: str
    offsets: np.ndarray  # (M, N, 2) int
    next_orientation: np.ndarray  # (M, N) int
    action_names: tuple[str, ...]
    version: int = LATTICE_VERSION
    backward: np.ndarray = field(default=None)  # (N,) bool: the action drives backwards
    # swept[j][i]: the (drow, dcol) cells a move covers between its start and its end
    swept: tuple = field(default=None)
    headings: np.ndarray = field(default=None)  # (M,) radians of each orientation

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, dtype=np.int64)
        nxt = np.asarray(self.next_orientation, dtype=np.int64)
        if off.ndim != 3 or off.shape[2] != 2:
            raise ValueError(f"offsets must be (M, N, 2), got {off.shape}")
        if nxt.shape != off.shape[:2]:
            raise ValueError(f"next_orientation must be {off.shape[:2]}, got {nxt.shape}")
        if nxt.min() < 0 or nxt.max() >= off.shape[0]:
            raise ValueError(f"next_orientation values must be in [0, {off.shape[0]})")
        if len(self.action_names) != off.shape[1]:
            raise ValueError(f"{off.shape[1]} actions need as many names, got "
                             f"{len(self.action_names)}")
        back = (np.zeros(off.shape[1], bool) if self.backward is None
                else np.asarray(self.backward, dtype=bool))
        m, n = nxt.shape
        if self.swept is not None and (len(self.swept) != m
                                       or any(len(row) != n for row in self.swept)):
            raise ValueError(f"swept must be {m} x {n} lists of cells")
        sw = (tuple(tuple(() for _ in range(n)) for _ in range(m)) if self.swept is None else
              tuple(tuple(tuple((int(a), int(b)) for a, b in self.swept[j][i]) for i in range(n))
                    for j in range(m)))
        head = (2 * np.pi * np.arange(m) / m if self.headings is None
                else np.asarray(self.headings, dtype=np.float64))
        if head.shape != (m,):
            raise ValueError(f"headings must have {m} entries, got {head.shape}")
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "next_orientation", nxt)
        object.__setattr__(self, "backward", back)
        object.__setattr__(self, "swept", sw)
        object.__setattr__(self, "headings", head)

    @property
    def sweeps(self) -> bool:
        """Whether some move covers cells between its start and its end."""
        return any(cells for row in self.swept for cells in row)
    @property
    def n_orientations(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.offsets.shape[1])

    @classmethod
    def kinematic(cls, n_orientations: int = 8) -> Lattice:
        """The default car-like lattice: 8 orientations x 6 actions."""
        steers = (-1, 0, 1)
        offsets = np.zeros((n_orientations, 6, 2), np.int64)
        nxt = np.zeros((n_orientations, 6), np.int64)
        names, back = [], []
        for i, (d, s) in enumerate((d, s) for d in (1, -1) for s in steers):
            names.append(f"{'forward' if d > 0 else 'backward'}_{['right', 'straight', 'left'][s + 1]}")
            back.append(d < 0)
            for j in range(n_orientations):
                g = (j + s) % n_orientations
                dr, dc = direction(g, n_orientations)
                offsets[j, i] = (d * dr, d * dc)
                nxt[j, i] = g
        return cls("kinematic", offsets, nxt, tuple(names), backward=np.array(back))

    @classmethod
    def holonomic(cls) -> Lattice:
        """The no-kinematics baseline: position-only states, 8 neighbour moves."""
        moves = [direction(k) for k in range(8)]
        offsets = np.array([moves], np.int64)
        names = tuple(f"move_{k * 45}" for k in range(8))
        return cls("holonomic", offsets, np.zeros((1, 8), np.int64), names)

    @classmethod
    def turning(cls, radius_cells: float) -> Lattice:
        """16 orientations, 3 forward moves each, turns no tighter than ``radius_cells``
        (see the module docstring)."""
        if not radius_cells >= 1.0:
            raise ValueError(f"the turning radius must be at least 1 cell, got {radius_cells}")
        quarter = [(1, 0), (2, 1), (1, 1), (1, 2)]  # (x = col, y = up)
        dirs = []
        for q in range(4):
            for x, y in quarter:
                for _ in range(q):
                    x, y = -y, x
                dirs.append((x, y))
        m = len(dirs)
        heads = np.array([np.arctan2(y, x) for x, y in dirs])
        offsets = np.zeros((m, 3, 2), np.int64)
        nxt = np.zeros((m, 3), np.int64)
        swept: list[list[tuple]] = []
        for j in range(m):
            row = []
            for i, turn in enumerate((-1, 0, 1)):  # right, straight, left
                g = (j + turn) % m
                if turn == 0:
                    end = np.array(dirs[j], float)
                    pts = np.outer(np.linspace(0, 1, 64), end)
                else:
                    end, pts = _turn(heads[j], heads[g], turn, radius_cells)
                cells = _thin_cells(pts)
                ex, ey = int(round(end[0])), int(round(end[1]))
                offsets[j, i] = (-ey, ex)
                nxt[j, i] = g
                row.append(tuple((-cy, cx) for cx, cy in cells[1:-1]))
            swept.append(row)
        names = ("forward_right", "forward_straight", "forward_left")
        return cls(f"turning-r{radius_cells:g}", offsets, nxt, names,
                   backward=np.zeros(3, bool), swept=tuple(tuple(r) for r in swept),
                   headings=heads)

    def expand(self, path: np.ndarray) -> np.ndarray:
        """The cells a state path covers, in order: each state, then the cells its move to
        the next state sweeps (with the orientation of the move's start). The path itself
        where no move sweeps; a step that is no move of the lattice is an error."""
        path = np.asarray(path, dtype=np.int64)
        if not self.sweeps or len(path) < 2:
            return path
        out = []
        for a, b in zip(path[:-1], path[1:], strict=True):
            out.append(a)
            i = self.action_between(a, b)
            out.extend((a[0] + dr, a[1] + dc, a[2]) for dr, dc in self.swept[int(a[2])][i])
        out.append(path[-1])
        return np.array(out, np.int64).reshape(-1, path.shape[1])

    def action_between(self, a: np.ndarray, b: np.ndarray) -> int:
        """The action that leads from state a to state b (ValueError when none does)."""
        j = int(a[2])
        ok = np.flatnonzero((self.offsets[j, :, 0] == b[0] - a[0])
                            & (self.offsets[j, :, 1] == b[1] - a[1])
                            & (self.next_orientation[j] == b[2]))
        if not len(ok):
            raise ValueError(f"no move of the {self.name} lattice leads from {list(a)} to "
                             f"{list(b)}")
        return int(ok[0])

    def step(self, state: tuple[int, int, int], action: int) -> tuple[int, int, int]:
        """The state (row, col, orientation) reached by one action."""
        r, c, j = state
        dr, dc = self.offsets[j, action]
        return int(r + dr), int(c + dc), int(self.next_orientation[j, action])

    def is_feasible(self, path: np.ndarray) -> bool:
        """True when every state of (K, 3) [row, col, orientation] follows from the previous."""
        path = np.asarray(path)
        for a, b in zip(path[:-1], path[1:], strict=True):
            j = int(a[2])
            ok = ((self.offsets[j, :, 0] == b[0] - a[0]) & (self.offsets[j, :, 1] == b[1] - a[1])
                  & (self.next_orientation[j] == b[2]))
            if not ok.any():
                return False
        return True

    def heading_orientation(self, drow: float, dcol: float) -> int:
        """The orientation nearest to a heading given as a picture-space vector."""
        if self.n_orientations == 1:
            return 0
        a = np.arctan2(-drow, dcol)
        diff = np.angle(np.exp(1j * (self.headings - a)))
        return int(np.argmin(np.abs(diff) + 1e-12 * np.arange(self.n_orientations)))

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "version": self.version,
               "offsets": self.offsets.tolist(),
               "next_orientation": self.next_orientation.tolist(),
               "action_names": list(self.action_names),
               "backward": self.backward.tolist()}
        if self.sweeps:  # lattices without swept cells keep the older form
            out["swept"] = [[[list(c) for c in cells] for cells in row] for row in self.swept]
            out["headings"] = self.headings.tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Lattice:
        if data.get("version") != LATTICE_VERSION:
            raise ValueError(f"lattice version {data.get('version')!r}; this toolkit reads "
                             f"{LATTICE_VERSION}")
        return cls(data["name"], np.array(data["offsets"]), np.array(data["next_orientation"]),
                   tuple(data["action_names"]), backward=np.array(data.get("backward")),
                   swept=data.get("swept"), headings=data.get("headings"))

    def builtin(self) -> Lattice:
        """The toolkit's own lattice of this name (``kinematic`` with as many orientations,
        ``holonomic``, ``turning-r<cells>``); ValueError when the name is none of those or its
        tables are not that lattice's (an edited offset under the same name)."""
        m = self.n_orientations
        if self.name == "kinematic":
            ref = Lattice.kinematic(m)
        elif self.name == "holonomic":
            ref = Lattice.holonomic()
        elif self.name.startswith("turning-r"):
            try:
                ref = Lattice.turning(float(self.name.removeprefix("turning-r")))
            except ValueError as err:
                raise ValueError(f"lattice {self.name!r}: {err}") from None
        else:
            raise ValueError(f"lattice {self.name!r} is not one of this toolkit's (kinematic, "
                             "holonomic, turning-r<cells>)")
        if not (self.same_as(ref) and np.array_equal(self.backward, ref.backward)
                and tuple(self.action_names) == tuple(ref.action_names)):
            raise ValueError(f"lattice {self.name!r}: its tables differ from the {self.name} "
                             "lattice's (edited by hand?)")
        return ref

    def same_as(self, other: Lattice) -> bool:
        return (self.offsets.shape == other.offsets.shape
                and np.array_equal(self.offsets, other.offsets)
                and np.array_equal(self.next_orientation, other.next_orientation)
                and self.swept == other.swept)


def hermite(end: np.ndarray, t0: np.ndarray, t1: np.ndarray, n: int = 400
            ) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) of the cubic Hermite curve from the origin (tangent t0) to ``end``
    (tangent t1), tangents scaled by the chord length, and its signed curvature at each."""
    L = float(np.hypot(*end))
    u = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, \
        u**3 - u**2
    p = h10 * L * t0 + h01 * end + h11 * L * t1 + h00 * 0.0
    d1 = ((6 * u**2 - 6 * u) * 0.0 + (3 * u**2 - 4 * u + 1) * L * t0
          + (-6 * u**2 + 6 * u) * end + (3 * u**2 - 2 * u) * L * t1)
    d2 = (6 * u - 4) * L * t0 + (-12 * u + 6) * end + (6 * u - 2) * L * t1
    with np.errstate(divide="ignore", invalid="ignore"):  # a degenerate curve: NaN, refused
        kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3
    return p, kappa


def _turn(h0: float, h1: float, sign: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The end cell and the curve of a turn from heading h0 to h1 (sign +1: left) whose
    curvature stays within 1 / radius and keeps its sign: the nearest cell to the circular
    arc's end, the arc's radius grown until the curve to that cell allows it."""
    t0 = np.array([np.cos(h0), np.sin(h0)])
    t1 = np.array([np.cos(h1), np.sin(h1)])
    rho = radius
    for _ in range(400):
        ideal = sign * rho * np.array([np.sin(h1) - np.sin(h0), np.cos(h0) - np.cos(h1)])
        end = np.round(ideal)
        pts, kappa = hermite(end, t0, t1)
        if np.hypot(*end) > 0 and (np.abs(kappa) <= 1.0 / radius).all() \
                and (sign * kappa >= -1e-12).all():
            return end, pts
        rho *= 1.02
    raise ValueError(f"no turn from {h0:.3f} to {h1:.3f} rad within radius {radius}")


def _thin_cells(pts: np.ndarray) -> list[tuple[int, int]]:
    """The cells (x, y) a curve of points passes through, in order, thinned to an
    8-connected sequence (a cell whose neighbours on either side touch is dropped)."""
    cells: list[tuple[int, int]] = []
    for x, y in np.floor(np.asarray(pts) + 0.5).astype(int):
        c = (int(x), int(y))
        if not cells or cells[-1] != c:
            cells.append(c)
    k = 1
    while k < len(cells) - 1:
        a, b = cells[k - 1], cells[k + 1]
        if max(abs(a[0] - b[0]), abs(a[1] - b[1])) <= 1:
            del cells[k]
        else:
            k += 1
    return cells
