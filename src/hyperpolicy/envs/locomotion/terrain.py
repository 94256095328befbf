"""Terrains for the locomotion tasks and the height-map sampler.

A :class:`Terrain` does three things:

1. ``add_to_scene(worldbody, asset)`` adds its geoms (and assets) to the scene XML once, before the
   model is compiled;
2. ``bind(model)`` looks up its ids in a compiled model and ``regenerate(model, rng)`` draws a new
   terrain for the next episode by writing the model arrays *in place* (``hfield_data`` for the
   variable terrain, ``body_pos``/``geom_size`` of the boxes for the obstacles) -- the XML is never
   recompiled per reset;
3. ``height(x, y)`` answers the terrain height under points from a numpy copy of the terrain
   (analytic, or a :class:`HeightGrid` with bilinear interpolation), which the termination test and the
   height map use instead of ray casts.

All terrains put the flat ground at z = 0 and the robot's start at the origin on flat ground.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

# ---------------------------------------------------------------------------------------------------
# height map sample pattern
# ---------------------------------------------------------------------------------------------------
HEIGHTMAP_BEHIND = 1.0  # m behind the torso
HEIGHTMAP_AHEAD = 4.0  # m ahead
HEIGHTMAP_SIDE = 4.0  # m to each side
HEIGHTMAP_SHAPE = (30, 47)  # (forward samples, lateral samples): 30 * 47 = 1410
HEIGHTMAP_SIZE = HEIGHTMAP_SHAPE[0] * HEIGHTMAP_SHAPE[1]
_HEIGHTMAP_NEAREST = 0.05  # first gap (m) next to the torso; the gaps grow geometrically from here


def _log_side(extent: float, n: int, first: float = _HEIGHTMAP_NEAREST) -> np.ndarray:
    """``n`` positions in (0, extent], gaps growing geometrically from ``first``; the last is ``extent``."""
    lo, hi = 1.0 + 1e-9, 10.0  # ratio r with first * (r^n - 1) / (r - 1) = extent, by bisection
    for _ in range(200):
        r = 0.5 * (lo + hi)
        if first * (r**n - 1) / (r - 1) > extent:
            hi = r
        else:
            lo = r
    gaps = first * r ** np.arange(n)
    return np.cumsum(gaps) * (extent / gaps.sum())


def _log_axis(neg_extent: float, pos_extent: float, n_neg: int, n_pos: int) -> np.ndarray:
    """0, then ``n_pos`` log-spaced samples up to ``pos_extent`` and ``n_neg`` down to ``-neg_extent``."""
    return np.concatenate([-_log_side(neg_extent, n_neg)[::-1], [0.0], _log_side(pos_extent, n_pos)])


def heightmap_offsets() -> np.ndarray:
    """Sample offsets in the torso heading frame, (1410, 2) [forward, left], row-major (30, 47).

    Forward axis: 6 samples behind (to -1 m), 0, 23 ahead (to 4 m); lateral: 0 and 23 to each side
    (to 4 m); the gaps grow geometrically from 5 cm at the torso, so the grid is densest under the robot.
    """
    fwd = _log_axis(HEIGHTMAP_BEHIND, HEIGHTMAP_AHEAD, 6, HEIGHTMAP_SHAPE[0] - 7)  # (30,)
    lat = _log_axis(HEIGHTMAP_SIDE, HEIGHTMAP_SIDE, 23, 23)  # (47,)
    f, s = np.meshgrid(fwd, lat, indexing="ij")  # (30, 47) each
    return np.stack([f.ravel(), s.ravel()], axis=1)


class HeightGrid:
    """Heights on a regular grid: ``z[r, c]`` at ``x = x0 + c * res``, ``y = y0 + r * res``."""

    def __init__(self, x0: float, y0: float, res: float, z: np.ndarray):
        self.x0, self.y0, self.res = float(x0), float(y0), float(res)
        self.z = z  # (rows, cols) float64
        self.nrow, self.ncol = z.shape

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear interpolation, clamped to the grid's edges (flat-index gathers: the height map's
        1410 samples cost a few tens of microseconds)."""
        u = np.clip((np.asarray(x, np.float64) - self.x0) * (1.0 / self.res), 0.0, self.ncol - 1.000001)
        v = np.clip((np.asarray(y, np.float64) - self.y0) * (1.0 / self.res), 0.0, self.nrow - 1.000001)
        c = u.astype(np.intp)
        r = v.astype(np.intp)
        u -= c  # fractional parts
        v -= r
        idx = r * self.ncol + c
        z = self.z.reshape(-1)
        z00, z01 = z.take(idx), z.take(idx + 1)
        idx += self.ncol
        z10, z11 = z.take(idx), z.take(idx + 1)
        top = z00 + (z01 - z00) * u
        return top + (z10 + (z11 - z10) * u - top) * v

    def sample_stacked(self, zs: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`sample` for K grids of this geometry at once: ``zs`` (K, rows, cols), x, y (K, M)."""
        K, R, C = zs.shape
        u = np.clip((x - self.x0) * (1.0 / self.res), 0.0, C - 1.000001)
        v = np.clip((y - self.y0) * (1.0 / self.res), 0.0, R - 1.000001)
        c = u.astype(np.intp)
        r = v.astype(np.intp)
        u -= c
        v -= r
        r += (np.arange(K) * R)[:, None]
        idx = r * C + c
        z = zs.reshape(-1)
        z00, z01 = z.take(idx), z.take(idx + 1)
        idx += C
        z10, z11 = z.take(idx), z.take(idx + 1)
        top = z00 + (z01 - z00) * u
        return top + (z10 + (z11 - z10) * u - top) * v

    def sample1(self, x: float, y: float) -> float:
        """Scalar :meth:`sample` without numpy overhead (the termination test runs it every step)."""
        u = min(max((x - self.x0) / self.res, 0.0), self.ncol - 1.000001)
        v = min(max((y - self.y0) / self.res, 0.0), self.nrow - 1.000001)
        c, r = int(u), int(v)
        fu, fv = u - c, v - r
        item, i = self.z.item, r * self.ncol + c
        top = item(i) * (1 - fu) + item(i + 1) * fu
        bot = item(i + self.ncol) * (1 - fu) + item(i + self.ncol + 1) * fu
        return top * (1 - fv) + bot * fv


# ---------------------------------------------------------------------------------------------------
# terrains
# ---------------------------------------------------------------------------------------------------
def _box(parent: ET.Element, name: str, pos, size, rgba: str = ".4 .4 .45 1") -> ET.Element:
    return ET.SubElement(
        parent,
        "geom",
        name=name,
        type="box",
        pos=" ".join(map(repr, map(float, pos))),
        size=" ".join(map(repr, map(float, size))),
        rgba=rgba,
    )


def _floor(worldbody: ET.Element, asset: ET.Element, half: float, **attrs) -> None:
    if asset.find("texture[@name='terrain_grid']") is None:
        ET.SubElement(
            asset,
            "texture",
            name="terrain_grid",
            type="2d",
            builtin="checker",
            rgb1=".1 .2 .3",
            rgb2=".2 .3 .4",
            width="300",
            height="300",
            mark="edge",
            markrgb=".2 .3 .4",
        )
        ET.SubElement(
            asset, "material", name="terrain_grid", texture="terrain_grid", texrepeat="1 1", texuniform="true"
        )
    ET.SubElement(
        worldbody,
        "geom",
        name="terrain/floor",
        type="plane",
        size=f"{half} {half} 0.1",
        material="terrain_grid",
        **attrs,
    )


def _walls(worldbody: ET.Element, x_lo: float, x_hi: float, half_w: float, height: float) -> None:
    t = 0.1  # half thickness
    cx, hx = 0.5 * (x_lo + x_hi), 0.5 * (x_hi - x_lo)
    _box(worldbody, "terrain/wall_front", (x_hi + t, 0, height / 2), (t, half_w + 2 * t, height / 2))
    _box(worldbody, "terrain/wall_back", (x_lo - t, 0, height / 2), (t, half_w + 2 * t, height / 2))
    _box(worldbody, "terrain/wall_left", (cx, half_w + t, height / 2), (hx, t, height / 2))
    _box(worldbody, "terrain/wall_right", (cx, -half_w - t, height / 2), (hx, t, height / 2))


class Terrain:
    """Base class: a static flat floor at z = 0."""

    mutable = False  # True when regenerate() writes the model (each env then needs its own MjModel)

    def __init__(self, floor_half_size: float = 100.0):
        self.floor_half_size = floor_half_size

    def add_to_scene(self, worldbody: ET.Element, asset: ET.Element) -> None:
        _floor(worldbody, asset, self.floor_half_size)

    def bind(self, model: mujoco.MjModel) -> None:
        """Look up this terrain's ids in a compiled model (called once per model)."""

    def regenerate(self, model: mujoco.MjModel, rng: np.random.Generator) -> None:
        """Draw the terrain of the next episode into ``model`` in place (no-op for static terrain)."""

    def height(self, x, y) -> np.ndarray:
        """Terrain height under the points ``(x, y)`` (arrays of one shape)."""
        return np.zeros(np.shape(x))

    def height1(self, x: float, y: float) -> float:
        """Scalar ``height``: the hot path's termination test."""
        return 0.0


class InclineTerrain(Terrain):
    """An infinite plane tilted by ``angle`` about the y axis, rising towards +x: z = x tan(angle)."""

    def __init__(self, angle_deg: float = 10.0, floor_half_size: float = 100.0):
        super().__init__(floor_half_size)
        self.angle = math.radians(angle_deg)
        self.slope = math.tan(self.angle)

    def add_to_scene(self, worldbody: ET.Element, asset: ET.Element) -> None:
        # rotating the plane by -angle about y turns its normal to (-sin, 0, cos): uphill along +x
        half = -0.5 * self.angle
        _floor(worldbody, asset, self.floor_half_size, quat=f"{math.cos(half)!r} 0 {math.sin(half)!r} 0")

    def height(self, x, y) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) * self.slope

    def height1(self, x: float, y: float) -> float:
        return x * self.slope


class ArenaTerrain(Terrain):
    """A flat square arena of side ``size`` centred on the origin, with walls (exploration)."""

    def __init__(self, size: float = 100.0, wall_height: float = 1.0):
        super().__init__(size / 2)
        self.size, self.wall_height = size, wall_height

    def add_to_scene(self, worldbody: ET.Element, asset: ET.Element) -> None:
        super().add_to_scene(worldbody, asset)
        _walls(worldbody, -self.size / 2, self.size / 2, self.size / 2, self.wall_height)


class VariableTerrain(Terrain):
    """A height field track along +x: flat stretches interleaved with hills, steps and rugged squares.

    The profile is redrawn every episode into ``model.hfield_data``; ``self.grid`` keeps the same
    heights (m) for lookups. The track starts flat around the origin.
    """

    mutable = True

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.x_lo, self.x_hi = cfg.track_x
        self.half_w = cfg.track_width / 2
        self.res = cfg.resolution
        self.ncol = int(round((self.x_hi - self.x_lo) / self.res)) + 1
        self.nrow = int(round(cfg.track_width / self.res)) + 1
        self.elevation = max(cfg.hill_height[1], cfg.step_height * cfg.step_count[1], cfg.rugged_height) + 0.1
        self.xs = self.x_lo + self.res * np.arange(self.ncol)
        self.ys = -self.half_w + self.res * np.arange(self.nrow)
        self.grid = HeightGrid(self.x_lo, -self.half_w, self.res, np.zeros((self.nrow, self.ncol)))
        self.hfield_id = -1

    def add_to_scene(self, worldbody: ET.Element, asset: ET.Element) -> None:
        ET.SubElement(
            asset,
            "hfield",
            name="terrain",
            nrow=str(self.nrow),
            ncol=str(self.ncol),
            size=f"{(self.x_hi - self.x_lo) / 2!r} {self.half_w!r} {self.elevation!r} 0.5",
        )
        ET.SubElement(
            worldbody,
            "geom",
            name="terrain/hfield",
            type="hfield",
            hfield="terrain",
            pos=f"{(self.x_hi + self.x_lo) / 2!r} 0 0",
            rgba=".35 .45 .4 1",
        )
        # walls along the track's sides keep robots on the height field
        _walls(worldbody, self.x_lo, self.x_hi, self.half_w, 1.0)

    def bind(self, model: mujoco.MjModel) -> None:
        self.hfield_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain")
        self.adr = int(model.hfield_adr[self.hfield_id])

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """A new terrain, (nrow, ncol) heights in metres."""
        c = self.cfg
        xs, n = self.xs, self.ncol
        z = np.zeros((self.nrow, n))
        x = c.start_flat  # the start (x < start_flat) stays flat
        kind_names = ("hill", "steps", "rugged")
        while x < self.x_hi:
            x += 2 * rng.uniform(*c.flat_half_length)  # a flat stretch
            kind = kind_names[rng.integers(3)]
            if kind == "hill":
                length, h = rng.uniform(*c.hill_length), rng.uniform(*c.hill_height)
                sel = (xs >= x) & (xs < x + length)
                z[:, sel] = h * np.sin(np.pi * (xs[sel] - x) / length) ** 2
            elif kind == "steps":
                k = int(rng.integers(c.step_count[0], c.step_count[1] + 1))
                treads = rng.uniform(*c.step_tread, size=2 * k - 1)
                levels = np.concatenate([np.arange(1, k + 1), np.arange(k - 1, 0, -1)]) * c.step_height
                length = treads.sum()
                edges = x + np.concatenate([[0.0], np.cumsum(treads)])
                for lo, hi, lv in zip(edges[:-1], edges[1:], levels):
                    z[:, (xs >= lo) & (xs < hi)] = lv
            else:  # rugged squares across the whole width
                length = rng.uniform(*c.rugged_length)
                sel = np.flatnonzero((xs >= x) & (xs < x + length))
                if sel.size:
                    sq = max(1, int(round(c.rugged_square / self.res)))
                    nr, nc = -(-self.nrow // sq), -(-sel.size // sq)
                    blocks = rng.uniform(0.0, c.rugged_height, size=(nr, nc))
                    z[:, sel] = np.repeat(np.repeat(blocks, sq, 0), sq, 1)[: self.nrow, : sel.size]
            x += length
        return z

    def regenerate(self, model: mujoco.MjModel, rng: np.random.Generator) -> None:
        z = self.draw(rng)
        self.grid.z[...] = z  # in place: the batched env may hold grid.z as a view of a stacked array
        model.hfield_data[self.adr : self.adr + z.size] = (z / self.elevation).ravel()

    def height(self, x, y) -> np.ndarray:
        return self.grid.sample(x, y)

    def height1(self, x: float, y: float) -> float:
        return self.grid.sample1(x, y)


class ObstacleTerrain(Terrain):
    """A walled flat arena with ``num_obstacles`` tall axis-aligned boxes placed anew every episode.

    Each box is a static body with one geom; regenerate() writes ``body_pos`` and ``geom_size`` (and the
    derived bounding volumes ``geom_rbound``/``geom_aabb``/``bvh_aabb``, which MuJoCo's collision
    broad- and mid-phase read) in place. ``self.grid`` rasterises the boxes for lookups.
    """

    mutable = True

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.x_lo, self.x_hi = cfg.arena_x
        self.half_w = cfg.arena_width / 2
        self.res = cfg.grid_resolution
        ncol = int(round((self.x_hi - self.x_lo) / self.res)) + 1
        nrow = int(round(cfg.arena_width / self.res)) + 1
        self.xs = self.x_lo + self.res * np.arange(ncol)
        self.ys = -self.half_w + self.res * np.arange(nrow)
        self.grid = HeightGrid(self.x_lo, -self.half_w, self.res, np.zeros((nrow, ncol)))
        self.boxes = np.zeros((cfg.num_obstacles, 4))  # (K, [cx, cy, hx, hy])

    def add_to_scene(self, worldbody: ET.Element, asset: ET.Element) -> None:
        super().add_to_scene(worldbody, asset)
        _walls(worldbody, self.x_lo, self.x_hi, self.half_w, self.cfg.obstacle_height)
        h = self.cfg.obstacle_height / 2
        for k in range(self.cfg.num_obstacles):
            # parked out of the arena until the first regenerate()
            body = ET.SubElement(
                worldbody, "body", name=f"terrain/obstacle{k}", pos=f"{self.x_hi + 10 + 3 * k} 0 {h}"
            )
            _box(body, f"terrain/obstacle{k}", (0, 0, 0), (0.5, 0.5, h), rgba=".55 .4 .35 1")

    def bind(self, model: mujoco.MjModel) -> None:
        k = self.cfg.num_obstacles
        self.body_ids = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"terrain/obstacle{i}") for i in range(k)]
        )
        self.geom_ids = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"terrain/obstacle{i}") for i in range(k)]
        )
        self.bvh_ids = model.body_bvhadr[self.body_ids]

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """Box centres and half sizes (K, 4), away from the start and inside the arena."""
        c = self.cfg
        out = np.zeros((c.num_obstacles, 4))
        for k in range(c.num_obstacles):
            for _ in range(100):
                hx, hy = rng.uniform(*c.obstacle_half_size, size=2)
                cx = rng.uniform(self.x_lo + hx, self.x_hi - hx)
                cy = rng.uniform(-self.half_w + hy, self.half_w - hy)
                if abs(cx) > hx + c.clear_radius or abs(cy) > hy + c.clear_radius:
                    break
            else:  # pragma: no cover - only with an arena too small for the clear zone
                cx, cy = self.x_hi - hx, self.half_w - hy
            out[k] = cx, cy, hx, hy
        return out

    def regenerate(self, model: mujoco.MjModel, rng: np.random.Generator) -> None:
        boxes = self.draw(rng)
        self.boxes = boxes
        h = self.cfg.obstacle_height / 2
        size = np.column_stack([boxes[:, 2], boxes[:, 3], np.full(len(boxes), h)])
        model.body_pos[self.body_ids] = np.column_stack([boxes[:, 0], boxes[:, 1], np.full(len(boxes), h)])
        model.geom_size[self.geom_ids] = size
        model.geom_rbound[self.geom_ids] = np.linalg.norm(size, axis=1)
        model.geom_aabb[self.geom_ids, 3:] = size
        model.bvh_aabb[self.bvh_ids, 3:] = size
        z = np.zeros_like(self.grid.z)
        for cx, cy, hx, hy in boxes:
            cs = (self.xs >= cx - hx) & (self.xs <= cx + hx)
            rs = (self.ys >= cy - hy) & (self.ys <= cy + hy)
            z[np.ix_(rs, cs)] = 2 * h
        self.grid.z[...] = z

    def height(self, x, y) -> np.ndarray:
        return self.grid.sample(x, y)

    def height1(self, x: float, y: float) -> float:
        return self.grid.sample1(x, y)
