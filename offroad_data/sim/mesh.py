"""The world as triangle meshes for ray casting, built tile by tile around the sensor.

Terrain tiles are 16 m squares whose vertex spacing depends on how far they are from the
sensor and from the road (0.125 m near the road, 0.25 m farther, 0.5 m at long range); skirts
hang below every tile edge so that rays never slip through the seams between resolutions.
Only tiles within range are in the ray-casting scene, so memory is bounded by the sensor's
range, not by the length of the drive.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from offroad_data.sim.world import (
    MATERIAL_BUSH,
    MATERIAL_CROWN,
    MATERIAL_GROUND,
    MATERIAL_ROAD,
    MATERIAL_ROCK,
    MATERIAL_TRUNK,
    Obstacle,
    World,
)

TILE = 16.0
LEVEL_RESOLUTION = (0.125, 0.25, 0.5)
FINE_RADIUS = 40.0  # metres from the sensor within which road tiles are at 0.125 m
MID_RADIUS = 64.0
FINE_ROAD_DISTANCE = 12.0
SKIRT = 0.6
# triangles of a terrain tile at each level (its grid and its four skirts; obstacles aside)
_TILE_TRIANGLES = tuple(2 * round(TILE / r) ** 2 + 8 * round(TILE / r) for r in LEVEL_RESOLUTION)


@dataclass(frozen=True)
class MeshPart:
    vertices: np.ndarray  # (V, 3) float64 world metres
    triangles: np.ndarray  # (T, 3) int32
    materials: np.ndarray  # (T,) uint8


def _grid_triangles(nx: int, ny: int) -> np.ndarray:
    idx = np.arange(nx * ny).reshape(ny, nx)
    a = idx[:-1, :-1].ravel()
    b = idx[:-1, 1:].ravel()
    c = idx[1:, :-1].ravel()
    d = idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)


def terrain_tile(world: World, ix: int, iy: int, level: int) -> MeshPart:
    """Mesh of terrain tile (ix, iy) at a level of detail, with skirts on its four edges."""
    res = LEVEL_RESOLUTION[level]
    n = int(round(TILE / res)) + 1
    xs = ix * TILE + np.arange(n) * res
    ys = iy * TILE + np.arange(n) * res
    gx, gy = np.meshgrid(xs, ys)
    gz, on_road = world.surface(gx, gy)
    on_road = on_road.ravel()
    verts = [np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)]
    tris = [_grid_triangles(n, n)]
    mats = [np.where(on_road[tris[0][:, 0]], MATERIAL_ROAD, MATERIAL_GROUND).astype(np.uint8)]
    idx = np.arange(n * n).reshape(n, n)
    offset = n * n
    for edge in (idx[0, :], idx[-1, :], idx[:, 0], idx[:, -1]):
        top = verts[0][edge]
        bottom = top - np.array([0.0, 0.0, SKIRT])
        k = len(edge)
        e0 = edge[:-1]
        e1 = edge[1:]
        b0 = offset + np.arange(k - 1)
        b1 = b0 + 1
        tris.append(np.concatenate([np.stack([e0, e1, b1], 1), np.stack([e0, b1, b0], 1)]))
        verts.append(bottom)
        mats.append(np.full(2 * (k - 1), MATERIAL_GROUND, np.uint8))
        offset += k
    return MeshPart(np.concatenate(verts), np.concatenate(tris).astype(np.int32),
                    np.concatenate(mats))


def _ellipsoid(center: np.ndarray, radii: np.ndarray, n_lat: int, n_lon: int,
               jitter: float = 0.0, rng: np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    unit = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    unit = unit.reshape(-1, 3)
    unit = np.concatenate([[[0, 0, -1.0]], unit, [[0, 0, 1.0]]])
    scale = np.ones(len(unit))
    if jitter and rng is not None:
        scale = 1.0 + jitter * rng.uniform(-1, 1, len(unit))
    verts = center + unit * radii * scale[:, None]
    tris = []
    rows = n_lat - 1
    for j in range(n_lon):
        j1 = (j + 1) % n_lon
        tris.append([0, 1 + j1, 1 + j])
        top = len(unit) - 1
        last = 1 + (rows - 1) * n_lon
        tris.append([top, last + j, last + j1])
        for r in range(rows - 1):
            a, b = 1 + r * n_lon + j, 1 + r * n_lon + j1
            c, d = a + n_lon, b + n_lon
            tris.append([a, b, d])
            tris.append([a, d, c])
    return verts, np.array(tris, dtype=np.int32)


def _cylinder(center: np.ndarray, radius: float, height: float, n: int = 10
              ) -> tuple[np.ndarray, np.ndarray]:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(ang) * radius, np.sin(ang) * radius, np.zeros(n)], 1)
    verts = np.concatenate([center + ring, center + ring + [0, 0, height]])
    tris = []
    for j in range(n):
        j1 = (j + 1) % n
        tris += [[j, j1, n + j1], [j, n + j1, n + j]]
    return verts, np.array(tris, dtype=np.int32)


def obstacle_mesh(ob: Obstacle) -> MeshPart:
    """Trunk and crown for a tree, a squat ellipsoid for a bush, a lumpy one for a rock."""
    rng = np.random.default_rng(ob.shape_seed)
    base = np.array([ob.x, ob.y, ob.z])
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    if ob.kind == "tree":
        trunk_h = ob.height - 1.2 * ob.crown_radius
        parts.append((*_cylinder(base - [0, 0, 0.3], ob.radius, trunk_h + 0.3), MATERIAL_TRUNK))
        crown_c = base + [0, 0, trunk_h + ob.crown_radius * 0.6]
        radii = np.array([ob.crown_radius, ob.crown_radius * rng.uniform(0.8, 1.0),
                          ob.crown_radius * 0.8])
        parts.append((*_ellipsoid(crown_c, radii, 6, 10, 0.15, rng), MATERIAL_CROWN))
    elif ob.kind == "bush":
        radii = np.array([ob.radius, ob.radius * rng.uniform(0.7, 1.0), 0.6 * ob.height])
        parts.append((*_ellipsoid(base + [0, 0, 0.4 * ob.height], radii, 6, 10, 0.15, rng),
                      MATERIAL_BUSH))
    else:
        radii = np.array([ob.radius, ob.radius * rng.uniform(0.6, 1.0), ob.height / 1.4])
        parts.append((*_ellipsoid(base + [0, 0, 0.4 * ob.height], radii, 5, 8, 0.2, rng),
                      MATERIAL_ROCK))
    verts, tris, mats, offset = [], [], [], 0
    for v, t, m in parts:
        verts.append(v)
        tris.append(t + offset)
        mats.append(np.full(len(t), m, np.uint8))
        offset += len(v)
    return MeshPart(np.concatenate(verts), np.concatenate(tris), np.concatenate(mats))


class SceneCache:
    """Keeps a ray-casting scene of the tiles in range of the sensor, rebuilt on tile change.

    Building a scene (Embree's BVH, in open3d's first cast) is the simulator's dearest step,
    about 0.5 us a triangle and a million and a half triangles a scene. Where the sensor's
    coming positions are known (``expect``), the tiles that every scene of a few tile
    changes in a row holds, at the same level of detail, go into one scene built once for
    them, and only the rest into a small scene at each change; a ray's hit is the nearer of
    the two, so the rays meet the same mesh as in one scene of all the tiles.
    """

    def __init__(self, world: World, max_range: float, cache_tiles: int = 400) -> None:
        self.world = world
        self.max_range = max_range
        self._parts: OrderedDict[tuple[int, int, int], MeshPart] = OrderedDict()
        self._cache_tiles = cache_tiles
        self._key: tuple | None = None
        self._plan: dict[tuple[float, float], frozenset] = {}
        self._held: frozenset | None = None  # the (i, j, level) tiles of ``scene``
        self.scene: o3d.t.geometry.RaycastingScene | None = None
        self.materials = np.zeros(0, np.uint8)
        self._fresh: o3d.t.geometry.RaycastingScene | None = None
        self._fresh_materials = np.zeros(0, np.uint8)
        self.origin = np.zeros(3)
        self.rebuilds = 0
        self.triangles = 0
        self.built_triangles = 0  # triangles put into scenes so far (what building costs)
        self.wanted_triangles = 0  # those of one scene of every tile at each change

    @staticmethod
    def key_of(sensor_xy: np.ndarray) -> tuple[float, float]:
        """The centre of the tile under the sensor: the scene changes when it does."""
        return (float((np.floor(sensor_xy[0] / TILE) + 0.5) * TILE),
                float((np.floor(sensor_xy[1] / TILE) + 0.5) * TILE))

    def _levels(self, sx: float, sy: float) -> dict[tuple[int, int], int]:
        reach = self.max_range + TILE
        i0, i1 = int(np.floor((sx - reach) / TILE)), int(np.floor((sx + reach) / TILE))
        j0, j1 = int(np.floor((sy - reach) / TILE)), int(np.floor((sy + reach) / TILE))
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        ii, jj = ii.ravel(), jj.ravel()
        # Distance from the sensor's tile centre to the nearest point of each tile.
        dx = np.maximum(np.abs((ii + 0.5) * TILE - sx) - TILE / 2, 0)
        dy = np.maximum(np.abs((jj + 0.5) * TILE - sy) - TILE / 2, 0)
        dist = np.hypot(dx, dy)
        keep = dist <= self.max_range + TILE * 0.75
        _, road_d, road_hw = self.world.road.locate((ii + 0.5) * TILE, (jj + 0.5) * TILE)
        road_near = np.abs(road_d) - road_hw - TILE * 0.71 <= FINE_ROAD_DISTANCE
        level = np.where((dist <= FINE_RADIUS) & road_near, 0, np.where(dist <= MID_RADIUS, 1, 2))
        return {(int(i), int(j)): int(lv) for i, j, lv, k in zip(ii, jj, level, keep, strict=True)
                if k}

    def _tiles(self, key: tuple[float, float]) -> frozenset:
        return frozenset((i, j, lv) for (i, j), lv in self._levels(*key).items())

    def expect(self, sensor_xys: np.ndarray, longest: int = 8) -> None:
        """The sensor's positions at the coming sweeps, in order (N, 2): plans which tiles
        the scenes of the tile changes to come share. The tile changes are taken in runs of
        up to ``longest``, each run the one that builds the fewest triangles a change (its
        shared scene once, plus what each change adds); on this project's drives that builds
        about half the triangles of a scene at every change."""
        keys: list[tuple[float, float]] = []
        for xy in np.asarray(sensor_xys, np.float64).reshape(-1, 2):
            key = self.key_of(xy)
            if not keys or keys[-1] != key:
                keys.append(key)
        tiles = [self._tiles(k) for k in keys]

        def cost(group) -> int:
            return sum(_TILE_TRIANGLES[lv] for _, _, lv in group)

        plan: dict[tuple[float, float], frozenset] = {}
        i = 0
        while i < len(keys):
            best: tuple[float, int, frozenset] | None = None
            for n in range(1, min(longest, len(keys) - i) + 1):
                shared = frozenset.intersection(*tiles[i:i + n])
                per_change = (cost(shared) + sum(cost(t - shared) for t in tiles[i:i + n])) / n
                if best is None or per_change < best[0]:
                    best = (per_change, n, shared)
            _, n, shared = best
            for k in keys[i:i + n]:
                plan.setdefault(k, shared)  # (a tile visited twice keeps its first plan)
            i += n
        self._plan = plan

    def _part(self, key: tuple[int, int, int]) -> MeshPart:
        if key in self._parts:
            self._parts.move_to_end(key)
            return self._parts[key]
        ix, iy, level = key
        tile = terrain_tile(self.world, ix, iy, level)
        obs = [obstacle_mesh(o) for o in self.world.obstacles_in_tile(ix, iy, TILE)]
        part = _merge([tile, *obs])
        self._parts[key] = part
        while len(self._parts) > self._cache_tiles:
            self._parts.popitem(last=False)
        return part

    def _merged(self, tiles) -> MeshPart:
        if not tiles:
            return MeshPart(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8))
        return _merge([self._part(t) for t in sorted(tiles)])

    def _build(self, merged: MeshPart) -> o3d.t.geometry.RaycastingScene | None:
        if len(merged.triangles) == 0:
            return None
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor((merged.vertices - self.origin).astype(np.float32)),
            o3d.core.Tensor(merged.triangles.astype(np.uint32)),
        )
        self.built_triangles += len(merged.triangles)
        return scene

    def update(self, sensor_xy: np.ndarray) -> bool:
        """Make the scene cover the sensor at ``sensor_xy``; True when it was rebuilt."""
        key = self.key_of(sensor_xy)
        if key == self._key:
            return False
        want = self._tiles(key)
        shared = self._plan.get(key)
        if not shared or not shared <= want:
            shared = want  # no plan for this tile: one scene of every tile
        if shared != self._held:
            merged = self._merged(shared)
            self.origin = np.array([key[0], key[1], float(np.median(merged.vertices[:, 2]))])
            self.scene = self._build(merged)
            self.materials = merged.materials
            self._held = shared
        fresh = self._merged(want - shared)
        self._fresh = self._build(fresh)
        self._fresh_materials = fresh.materials
        self.triangles = len(self.materials) + len(fresh.materials)  # every wanted tile's
        self.wanted_triangles += self.triangles
        self._key = key
        self.rebuilds += 1
        return True

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """Cast rays given in world coordinates; returns t_hit (inf: no hit), material, normal."""
        rays = o3d.core.Tensor(np.concatenate([origins - self.origin, directions],
                                              axis=1).astype(np.float32))
        t_hit, material, normal = self._cast_one(self.scene, self.materials, rays)
        if self._fresh is not None:  # the nearer of the two scenes' hits
            t2, m2, n2 = self._cast_one(self._fresh, self._fresh_materials, rays)
            nearer = t2 < t_hit
            t_hit = np.where(nearer, t2, t_hit)
            material = np.where(nearer, m2, material)
            normal[nearer] = n2[nearer]
        return {"t_hit": t_hit, "material": material, "normal": normal}

    @staticmethod
    def _cast_one(scene, materials: np.ndarray, rays) -> tuple[np.ndarray, ...]:
        ans = scene.cast_rays(rays)
        t_hit = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy()
        hit = np.isfinite(t_hit)
        material = np.zeros(len(t_hit), np.uint8)
        material[hit] = materials[prim[hit]]
        return t_hit, material, ans["primitive_normals"].numpy()


def _merge(parts: list[MeshPart]) -> MeshPart:
    verts, tris, mats, offset = [], [], [], 0
    for p in parts:
        verts.append(p.vertices)
        tris.append(p.triangles + offset)
        mats.append(p.materials)
        offset += len(p.vertices)
    return MeshPart(np.concatenate(verts), np.concatenate(tris), np.concatenate(mats))
