"""Everything static beside and over the road, drawn from the seed.

The roadside is cut into zones (forest, open fields, rural with utility poles, suburban with
houses and signs) of a few hundred metres each, so one drive passes through several kinds of
scenery and no two seeds look alike. Props are numpy columns sorted by arc length ``s`` so the
renderer finds what is in view with one ``searchsorted``. Tunnels and underpasses sit on the
straight-ish stretches of the road (a curved tunnel would hide its exit, and the renderer does
not model that occlusion). Appearance (asphalt tone, marking wear, grass colour) is per drive.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .lighting import LightSchedule
from .road import Road, RoadLayout, generate_road, random_layout
from .roadgeom import RoadGeometry

__all__ = ["Props", "Tunnel", "Appearance", "Scene", "build_scene", "build_road", "ZONES"]

ZONES = ("forest", "open", "rural", "suburban")
# per zone and side: mean spacing (m) of trees, poles (0 = none), houses, signs
_DENSITY = {
    "forest": dict(tree=5.0, pole=0.0, house=0.0, sign=250.0, bush=12.0),
    "open": dict(tree=45.0, pole=0.0, house=400.0, sign=300.0, bush=18.0),
    "rural": dict(tree=22.0, pole=45.0, house=160.0, sign=200.0, bush=20.0),
    "suburban": dict(tree=18.0, pole=38.0, house=35.0, sign=90.0, bush=15.0),
}


@dataclass
class Props:
    """One kind of prop: columns of equal length, sorted by ``s``."""

    cols: dict[str, np.ndarray]
    # ``s`` as a Python list, for window(); made on first use (with the array it was made of)
    _s_list: tuple[np.ndarray, list[float]] | None = field(default=None, init=False,
                                                          repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.cols["s"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.cols[name]

    def window(self, s0: float, s1: float) -> slice:
        """The rows with ``s0 <= s < s1``: ``searchsorted`` (left) of both ends, done by
        ``bisect`` on the column as a list (the same answer for a sorted column without
        NaN; the renderer asks a dozen times per frame, and numpy's call costs a few times
        more than the search)."""
        s = self.cols["s"]
        kept = self._s_list
        if kept is None or kept[0] is not s:
            kept = self._s_list = (s, s.tolist())
        values = kept[1]
        return slice(bisect_left(values, s0), bisect_left(values, s1))

    @staticmethod
    def build(rows: dict[str, list], road: Road) -> Props:
        cols = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items()}
        order = np.argsort(cols["s"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        cols["x"], cols["y"] = road.to_world(cols["s"], cols["d"])
        return Props(cols)


@dataclass(frozen=True)
class Tunnel:
    """A covered stretch of road from ``s0`` to ``s1``: a tunnel, or an underpass (a bridge)."""

    s0: float
    s1: float
    kind: str  # "tunnel" | "underpass"
    height_m: float
    face: tuple[int, int, int]  # BGR of the portal or bridge

    def covers(self, s: float) -> bool:
        return self.s0 <= s < self.s1


@dataclass(frozen=True)
class Appearance:
    """Per-drive look: base colours (BGR at full daylight) and how worn the markings are."""

    asphalt: tuple[int, int, int]
    shoulder: tuple[int, int, int]
    verge: tuple[int, int, int]
    grass: tuple[int, int, int]
    white: tuple[int, int, int]
    yellow: tuple[int, int, int]
    wear: float  # 0 fresh paint .. 0.6 faded
    dash_m: float
    gap_m: float
    texture: float  # contrast of the surface noise


@dataclass
class Scene:
    seed: int
    road: Road
    layout: RoadLayout
    look: Appearance
    light: LightSchedule
    trees: Props
    poles: Props
    houses: Props
    signs: Props
    bushes: Props
    patches: Props
    tunnels: list[Tunnel]
    guardrails: list[tuple[float, float, int]]  # (s0, s1, side +1 left / -1 right)
    zones: list[tuple[float, str]] = field(default_factory=list)

    @cached_property
    def geometry(self) -> RoadGeometry:
        """The road's centre line as the renderer samples it (fast, same values)."""
        return RoadGeometry(self.road)

    @property
    def outer_right(self) -> float:
        """d beyond which the ground is open roadside (edge + shoulder + verge)."""
        return self.layout.right_edge - self.layout.shoulder_m - self.layout.verge_m

    @property
    def outer_left(self) -> float:
        return self.layout.left_edge + self.layout.shoulder_m + self.layout.verge_m

    def tunnel_at(self, s: float) -> Tunnel | None:
        for tunnel in self.tunnels:
            if tunnel.covers(s):
                return tunnel
        return None

    def params(self) -> dict:
        """The world's parameters for drive.toml's [sim] table."""
        lay = self.layout
        return {
            "seed": self.seed, "road_length_m": round(self.road.length, 1),
            "road_digest": self.road.digest(),
            "lane_width_m": round(lay.lane_width_m, 3), "lanes_ours": lay.lanes_ours,
            "lanes_oncoming": lay.lanes_oncoming, "ego_lane": lay.ego_lane,
            "shoulder_m": round(lay.shoulder_m, 2),
            "min_radius_m": round(float(1.0 / max(np.abs(self.road.kappa).max(), 1e-6)), 1),
            "tunnels": sum(t.kind == "tunnel" for t in self.tunnels),
            "underpasses": sum(t.kind == "underpass" for t in self.tunnels),
            "zones": sorted({z for _, z in self.zones}),
        }


def build_road(seed: int, length_m: float) -> Road:
    """The road of ``seed`` alone (what a controller rebuilds without the rest of the scene)."""
    rng = np.random.default_rng([seed, 0])
    return generate_road(rng, length_m, random_layout(rng))


def build_scene(seed: int, length_m: float, duration_s: float) -> Scene:
    """The whole static world for ``seed``; each component draws from its own generator."""
    road = build_road(seed, length_m)  # draws from generator [seed, 0]
    layout = road.layout
    rngs = {k: np.random.default_rng([seed, k]) for k in range(1, 6)}
    tunnels = _tunnels(rngs[1], road)
    zones = _zones(rngs[2], road.length)
    props = _props(rngs[2], road, layout, zones, tunnels)
    return Scene(
        seed=seed, road=road, layout=layout, look=_appearance(rngs[3]),
        light=LightSchedule(rngs[4], duration_s), tunnels=tunnels, zones=zones,
        guardrails=_guardrails(rngs[5], road, tunnels), patches=_patches(rngs[5], road, layout),
        **props,
    )


def _appearance(rng: np.random.Generator) -> Appearance:
    tone = rng.uniform(52, 118)
    dry = rng.random()  # 0 lush green .. 1 dry summer grass
    grass = (40 + 25 * dry, 95 + 25 * dry, 55 + 85 * dry)
    dash = float(rng.choice([3.0, 3.0, 4.5]))
    return Appearance(
        asphalt=_bgr((tone, tone * rng.uniform(0.98, 1.02), tone * rng.uniform(0.98, 1.05))),
        shoulder=_bgr((tone * 1.08, tone * 1.08, tone * 1.1)),
        verge=_bgr(rng.uniform([95, 110, 120], [125, 140, 160])),
        grass=_bgr(grass), white=_bgr((228, 230, 232)), yellow=_bgr((40, 175, 220)),
        wear=float(rng.uniform(0.0, 0.55)), dash_m=dash, gap_m=dash * 3.0,
        texture=float(rng.uniform(0.5, 1.0)),
    )


def _bgr(values) -> tuple[int, int, int]:
    b, g, r = (int(min(max(round(float(v)), 0), 255)) for v in values)
    return (b, g, r)


def _tunnels(rng: np.random.Generator, road: Road) -> list[Tunnel]:
    """Underpasses about every 1.2 km, tunnels every 3 km, on stretches with R > 600 m."""
    out: list[Tunnel] = []
    s = 250.0 + rng.exponential(500.0)
    straight = np.abs(road.kappa) < 1.0 / 600.0
    while s < road.length - 600.0:
        kind = "tunnel" if rng.random() < 0.3 else "underpass"
        length = rng.uniform(90.0, 420.0) if kind == "tunnel" else rng.uniform(9.0, 22.0)
        i0, i1 = int((s - 80.0) / 0.5), int((s + length + 40.0) / 0.5)
        if straight[i0:i1].all():
            grey = rng.uniform(115.0, 175.0)
            face = _bgr((grey, grey * rng.uniform(0.97, 1.02), grey * rng.uniform(1.0, 1.06)))
            height = rng.uniform(5.2, 6.5) if kind == "tunnel" else rng.uniform(4.8, 5.8)
            out.append(Tunnel(float(s), float(s + length), kind, float(height), face))
            s += length + rng.exponential(1100.0) + 150.0
        else:
            s += 60.0
    return out


def _zones(rng: np.random.Generator, length: float) -> list[tuple[float, str]]:
    zones, s = [], 0.0
    while s < length:
        zones.append((s, str(rng.choice(ZONES))))
        s += float(rng.uniform(250.0, 1400.0))
    return zones


def _props(rng: np.random.Generator, road: Road, lay: RoadLayout,
           zones: list[tuple[float, str]], tunnels: list[Tunnel]) -> dict[str, Props]:
    rows: dict[str, dict[str, list]] = {k: {} for k in ("trees", "poles", "houses", "signs",
                                                          "bushes")}
    right = lay.right_edge - lay.shoulder_m - lay.verge_m
    left = lay.left_edge + lay.shoulder_m + lay.verge_m
    bounds = [z[0] for z in zones[1:]] + [road.length]
    for (z0, kind), z1 in zip(zones, bounds, strict=True):
        dens = _DENSITY[kind]
        for side, edge in ((-1.0, right), (1.0, left)):
            _place(rng, rows["trees"], z0, z1, dens["tree"], side, edge, (1.0, 22.0), _tree)
            _place(rng, rows["bushes"], z0, z1, dens["bush"], side, edge, (0.3, 12.0), _bush)
            _place(rng, rows["houses"], z0, z1, dens["house"], side, edge, (8.0, 30.0), _house)
        # utility poles run along one side at a near-constant offset, wired together
        pole_side = -1.0 if rng.random() < 0.6 else 1.0
        _place(rng, rows["poles"], z0, z1, dens["pole"], pole_side,
               right if pole_side < 0 else left, (0.8, 1.6), _pole, regular=True)
        _place(rng, rows["signs"], z0, z1, dens["sign"], -1.0, right, (0.3, 1.0), _sign)
    covered = [(t.s0 - 8.0, t.s1 + 8.0) for t in tunnels]
    out = {}
    for name, table in rows.items():
        if not table:
            table = {k: [] for k in _FIELDS[name]}
        keep = [not any(a <= s <= b for a, b in covered) for s in table["s"]]
        table = {k: [v for v, ok in zip(col, keep, strict=True) if ok] for k, col in table.items()}
        out[name] = Props.build(table, road)
    return out


_FIELDS = {
    "trees": ("s", "d", "trunk_h", "crown_r", "crown_z", "shade", "conifer"),
    "bushes": ("s", "d", "r", "shade"),
    "houses": ("s", "d", "width", "depth", "height", "colour", "roof"),
    "poles": ("s", "d", "height"),
    "signs": ("s", "d", "w", "h", "post_h", "colour"),
}


def _place(rng, table: dict, z0: float, z1: float, spacing: float, side: float, edge: float,
           offset: tuple[float, float], make, regular: bool = False) -> None:
    """Scatter props along [z0, z1) on one side, ``offset`` metres beyond ``edge``."""
    if spacing <= 0.0:
        return
    s = z0 + rng.uniform(0.0, spacing)
    lateral = rng.uniform(*offset)
    while s < z1:
        d_out = lateral + rng.normal(0.0, 0.1) if regular else rng.uniform(*offset)
        row = {"s": s, "d": edge + side * d_out, **make(rng)}
        for key, value in row.items():
            table.setdefault(key, []).append(value)
        s += spacing * (rng.uniform(0.9, 1.1) if regular else rng.exponential(1.0) + 0.15)


def _tree(rng) -> dict:
    conifer = rng.random() < 0.35
    height = rng.uniform(5.0, 16.0)
    return {"trunk_h": height * (0.25 if conifer else 0.45), "crown_r": rng.uniform(1.4, 3.8),
            "crown_z": height * (0.55 if conifer else 0.72), "shade": rng.random(),
            "conifer": float(conifer)}


def _bush(rng) -> dict:
    return {"r": rng.uniform(0.4, 1.3), "shade": rng.random()}


def _house(rng) -> dict:
    return {"width": rng.uniform(7.0, 16.0), "depth": rng.uniform(6.0, 12.0),
            "height": rng.uniform(3.0, 7.5), "colour": rng.random(), "roof": rng.random()}


def _pole(rng) -> dict:
    return {"height": rng.uniform(8.0, 10.5)}


def _sign(rng) -> dict:
    return {"w": rng.uniform(0.6, 2.4), "h": rng.uniform(0.6, 1.6),
            "post_h": rng.uniform(1.5, 2.4), "colour": float(rng.integers(0, 4))}


def _guardrails(rng: np.random.Generator, road: Road,
                tunnels: list[Tunnel]) -> list[tuple[float, float, int]]:
    """Guard rails on the outside of sharper curves and at random stretches."""
    out = []
    s = rng.uniform(100.0, 600.0)
    while s < road.length:
        i = int(s / 0.5)
        k = float(road.kappa[min(i, len(road.kappa) - 1)])
        side = -1 if k > 0 else 1  # outside of the curve (left-hand curve: right side)
        if abs(k) < 1.0 / 400.0:
            side = -1 if rng.random() < 0.7 else 1
        length = rng.uniform(60.0, 400.0)
        if not any(t.s0 - 20 < s + length and s < t.s1 + 20 for t in tunnels):
            out.append((float(s), float(s + length), side))
        s += length + rng.exponential(700.0)
    return out


def _patches(rng: np.random.Generator, road: Road, lay: RoadLayout) -> Props:
    """Repaired or worn rectangles of asphalt, darker or lighter than the surface around."""
    rows: dict[str, list] = {"s": [], "d": [], "length": [], "width": [], "tone": []}
    s = rng.exponential(60.0)
    while s < road.length:
        rows["s"].append(s)
        rows["d"].append(rng.uniform(lay.right_edge + 0.5, lay.left_edge - 0.5))
        rows["length"].append(rng.uniform(1.5, 25.0))
        rows["width"].append(rng.uniform(0.6, 3.5))
        rows["tone"].append(rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.22))
        s += rng.exponential(70.0) + 5.0
    return Props.build(rows, road)
