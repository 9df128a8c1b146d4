"""The yarn pick-up scene (dissertation 3.7) as a MuJoCo model: plate, fork, yarn.

Everything is in the fork demonstrations' own frame (metres, z up), so a demonstrated or
decoded fork path drives the fork as it is. The geometry was chosen from the fork data
(`derive_plate` recomputes it from any such data; tests check these constants against
`../shared/data/fork_yarn/train.npz`):

* Plate floor: the fork tips' lowest points lie at z = 0.0182 m (sd 0.4 mm over the 240
  demonstrations); the floor's top is there less the prong radius, so a tip on its path
  touches the floor. Centre: the smallest circle enclosing every tip point within 3 mm of the
  floor, (0.4019, 0.7050), radius 0.0760 m, which is the floor radius (+ the prong radius).
* Wall: the tips' climb traces the wall's profile. Binned by height, the median tip radius
  rises from 72.6 mm at 2.5 mm to 74.0 (4 mm), 75.4 (6), 76.2 (8), 77.2 (11), 77.9 (15),
  78.6 (20) and 79.2 mm at 26 mm (p10-p90 within +-1 mm up to 20 mm, so the tips follow a
  surface there): the floor turns up into the wall through a fillet (47 degrees at the bottom,
  steepening to 84 near the rim). `WALL_PROFILE` is that median profile offset by the prong
  radius (the tracked point is the prongs' centreline end), as (radius, height) knots from
  (70.7 mm, 0) to (80.4 mm, 30 mm); the rim is 30 mm high, below the 40 mm success height.
  (An earlier single straight wall at the median climbing radius stood 2-3 mm inside the
  path at the bottom: the fork jammed the yarn into its foot, where it stayed.)
* MuJoCo collides meshes as convex hulls, so the concave plate is built from convex parts: a
  cylinder for the floor and, in each of `wall_segments` azimuth sectors, one box per
  profile interval, its inner face on the profile.
* Fork (EcoChoice-like plastic fork, convex parts), in its tip frame: the prongs run along +Z
  and end at the origin (the point the demonstrations track), +Y is the face normal, the handle
  leaves the head towards -Z, bent up towards +Y by `neck_angle`. The data fix that reading
  (measured over the 240 demonstrations): on the floor the tip moves along +Z (median cosine
  0.96), i.e. tines first; at touchdown +Z points 26 degrees below horizontal (p10-p90 19-40),
  as a fork slides under food; while the tip climbs the wall +Z is level (median 1 degree) and
  at the end it points 14 degrees up, with +Y (the face) up throughout (its z-component never
  below 0.89 in the median demonstration): the yarn is carried on the tines. (An earlier
  version read +Y as the handle, a fork held upright and pushing with its face; it needed a
  curled hook to lift anything at all.) For contacts the prong area is one solid convex mesh,
  as wide as the four prongs and 1.8 mm thick, tapering to 0.5 mm at the tips over 8 mm (a
  plastic fork's tines are thin at the end; the tips slide under the yarn); separate prongs
  would let a soft-contact capsule slip between them, which the real yarn, thicker than the
  gaps, cannot. Measured on 160 trials (20 demonstrations at poses by their floor sweep; with
  the stiff 2 g yarn of that time, below), success did not change beyond noise (8-11 %) with:
  fork friction 1.0 or 1.5, plate friction 0.3 (0.6: 6 %), yarn 4x less stiff, rolling
  friction, a 3 mm yarn (a 1.75 mm one: 2 %), a wider and longer head, raised prong ridges,
  3 or 6 s instead of 4 s per path. With that yarn the dominant failures
  are a yarn that only the first few millimetres of the tines get under (it slides off when the
  fork leaves the wall) and one the head (20 mm wide) misses to the side.
  The fork is a mocap body: it follows its path exactly and touches only the yarn (a soft
  weld with plate contacts fought the walls and went unstable with the fork's tiny inertia).
  So that a yarn squeezed between fork and plate is pushed out rather than through, the floor
  is 2 cm thick and the walls 8 mm, and the yarn's contacts are soft.
* Yarn: 11 overlapping capsules, 7 cm fully stretched, joined by pairs of hinges with
  stiffness towards resting angles that each trial draws at random (`sim.YarnSim.place_yarn`).
  It is limp: 0.25 g (a bulky 5 mm yarn), joint stiffness 5e-7 N m/rad (EI about 3e-9 N m^2).
  Until 2026-12-18 it weighed 2 g with a 400x stiffer joint (2e-4); it then lay across the
  fork like a rod and slid off, and 2 % of the trials of real demonstrations at their own labels
  lifted it (every real one did). `benchmarks/yarn_physics.py` measures that rate against the
  yarn's mass, stiffness and joint armature (docs/BENCHMARKS.md, "Yarn physics"). On the
  seeds that chose it the rate rose to about a third; on fresh seeds it is 12-18 % for any
  stiffness of 1e-6 or less (within noise of each other) against 2 % before. A lighter joint
  armature (2e-9 instead of 2e-7) lost most of the gain, so the armature stays as it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: plate centre (x, y) and floor-top height in the demonstration frame (m), from the fork data
PLATE_CENTER = (0.4019, 0.7050)
TIP_FLOOR_Z = 0.0182


#: the wall's inner surface as (radius from the plate centre, height above the floor) knots (m):
#: the demonstrations' median tip profile while climbing, offset by the prong radius (`derive_plate`)
WALL_PROFILE = ((0.0707, 0.0), (0.0733, 0.0028), (0.0761, 0.0065), (0.0781, 0.0117), (0.0795, 0.0208),
                (0.0804, 0.0300))


@dataclass(frozen=True)
class PlateGeometry:
    """The plate: floor disc plus a ring of wall segments (metres, demonstration frame)."""

    center: tuple[float, float] = PLATE_CENTER
    floor_z: float = TIP_FLOOR_Z - 0.0009  # floor top: the lowest tip height less the prong radius
    wall_profile: tuple[tuple[float, float], ...] = WALL_PROFILE
    wall_thickness: float = 0.008
    wall_segments: int = 36
    friction: float = 0.3  # smooth plastic; used for yarn contacts (geom priority)

    @property
    def floor_radius(self) -> float:
        """Where the flat floor ends and the wall's fillet begins."""
        return self.wall_profile[0][0]

    @property
    def rim_height(self) -> float:
        """The wall's top above the floor."""
        return self.wall_profile[-1][1]


@dataclass(frozen=True)
class ForkGeometry:
    """A four-prong plastic fork in its tip frame: +Z along the prongs towards their tips (the
    origin), +Y the face normal (the concave side, up while scooping), the handle towards -Z."""

    prong_radius: float = 0.0009  # half the prongs' thickness
    prong_spacing: float = 0.0062
    prong_length: float = 0.030
    palm_length: float = 0.016
    neck_angle: float = 0.25  # rad: the handle rises out of the head's plane towards +Y
    handle_length: float = 0.12
    handle_width: float = 0.010
    thickness: float = 0.0018
    taper_length: float = 0.008  # the prongs thin towards their tips over this length
    tip_thickness: float = 0.0005
    friction: float = 1.0  # used for yarn contacts (geom priority)

    def head_vertices(self) -> np.ndarray:
        """The contact head's corners (12, 3): a plate as wide as the prongs, `2 prong_radius`
        thick, tapering to `tip_thickness` at the tips (a convex hull, so one mesh geom)."""
        t, e, w = self.prong_radius, self.tip_thickness / 2, self.head_width / 2
        return np.array([[sx, sy * h, z] for sx in (-w, w) for sy in (-1, 1)
                         for h, z in ((t, -self.prong_length), (t, -self.taper_length), (e, 0.0))])

    @property
    def head_width(self) -> float:
        """Across the four prongs."""
        return 3 * self.prong_spacing + 2 * self.prong_radius


@dataclass(frozen=True)
class YarnGeometry:
    """The yarn: a chain of capsules (3.7: eleven, 7 cm fully outstretched)."""

    capsules: int = 11
    length: float = 0.07
    radius: float = 0.0025
    mass: float = 0.00025  # kg: a bulky 5 mm yarn, 7 cm
    stiffness: float = 5e-7  # N m / rad per joint, towards the resting angle: a limp yarn (module docstring)
    damping: float = 5e-8
    armature: float = 2e-7  # kg m^2 added to each joint, for the solver's stability
    friction: float = 1.0
    rolling: float = 0.001
    condim: int = 4

    @property
    def spacing(self) -> float:
        """Distance between neighbouring capsule centres."""
        return (self.length - 2 * self.radius) / self.capsules


@dataclass(frozen=True)
class SceneSpec:
    """Everything that fixes the scene's MuJoCo model (the per-trial yarn state is not here)."""

    plate: PlateGeometry = field(default_factory=PlateGeometry)
    fork: ForkGeometry = field(default_factory=ForkGeometry)
    yarn: YarnGeometry = field(default_factory=YarnGeometry)
    timestep: float = 0.001
    camera_height: float = 0.30  # the overhead camera above the plate centre (m)
    camera_fovy: float = 45.0
    camera_pixels: int = 240


def _fmt(v: Any) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _fork_geoms(f: ForkGeometry) -> list[str]:
    """Visual prongs; for contacts the prong area is one solid plate (soft contacts would let a
    yarn capsule slip between separate thin prongs, which the real yarn, thicker than the gaps,
    cannot); then the palm and the handle, bent up out of the head's plane by `neck_angle`."""
    geoms = []
    vis = 'class="fork" contype="0" conaffinity="0" group="1"'
    for i in range(4):
        x = (i - 1.5) * f.prong_spacing
        geoms.append(f'<geom {vis} name="prong{i}" type="capsule" size="{f.prong_radius}" '
                     f'fromto="{_fmt([x, 0, -f.prong_length, x, 0, -f.prong_radius])}"/>')
    half_w = f.head_width / 2
    geoms.append('<geom class="fork" name="head" type="mesh" mesh="fork_head" rgba="0 0 0 0" group="3"/>')
    z0 = -f.prong_length
    palm = _fmt([half_w, f.thickness / 2, f.palm_length / 2])
    at = _fmt([0, 0, z0 - f.palm_length / 2])
    geoms.append(f'<geom class="fork" name="palm" type="box" size="{palm}" pos="{at}"/>')
    z1 = z0 - f.palm_length
    a = f.neck_angle
    mid = [0.0, math.sin(a) * f.handle_length / 2, z1 - math.cos(a) * f.handle_length / 2]
    geoms.append(f'<geom class="fork" name="handle" type="box" '
                 f'size="{_fmt([f.handle_width / 2, f.thickness / 2, f.handle_length / 2])}" '
                 f'pos="{_fmt(mid)}" euler="{_fmt(a)} 0 0"/>')
    return geoms


def _wall_geoms(p: PlateGeometry) -> list[str]:
    """One box per profile interval and azimuth segment, its inner face on the profile."""
    geoms = []
    knots = p.wall_profile
    for k in range(p.wall_segments):
        phi = 2 * math.pi * k / p.wall_segments
        cphi, sphi = math.cos(phi), math.sin(phi)
        for j in range(len(knots) - 1):
            (r0, h0), (r1, h1) = knots[j], knots[j + 1]
            length = math.hypot(r1 - r0, h1 - h0)
            ur, uh = (r1 - r0) / length, (h1 - h0) / length  # up the wall
            nr, nh = uh, -ur  # into the wall
            ext = 0.001  # past the knots, so that neighbours overlap (the profile is concave: hidden)
            rc = (r0 + r1) / 2 + nr * p.wall_thickness / 2
            hc = (h0 + h1) / 2 + nh * p.wall_thickness / 2
            half_width = math.pi * (max(r0, r1) + p.wall_thickness) / p.wall_segments * 1.08
            x_axis = [nr * cphi, nr * sphi, nh]
            y_axis = [-sphi, cphi, 0.0]
            geoms.append(f'<geom class="plate" name="wall{k}_{j}" type="box" '
                         f'size="{_fmt([p.wall_thickness / 2, half_width, length / 2 + ext])}" '
                         f'pos="{_fmt([p.center[0] + rc * cphi, p.center[1] + rc * sphi, p.floor_z + hc])}" '
                         f'xyaxes="{_fmt(x_axis + y_axis)}"/>')
    return geoms


def _yarn_bodies(y: YarnGeometry) -> str:
    s, half = y.spacing, y.spacing / 2
    mass = y.mass / y.capsules
    joint = (f'stiffness="{y.stiffness:g}" damping="{y.damping:g}" armature="{y.armature:g}" '
             'limited="true" range="-1.2 1.2"')
    xml = []
    for i in range(y.capsules):
        if i == 0:
            xml.append('<body name="yarn0" pos="0 0 0"><freejoint name="yarn_root"/>')
        else:
            xml.append(f'<body name="yarn{i}" pos="{_fmt([s, 0, 0])}">'
                       f'<joint name="yarn{i}_bend" type="hinge" axis="0 0 1" pos="{_fmt([-half, 0, 0])}" {joint}/>'
                       f'<joint name="yarn{i}_lift" type="hinge" axis="0 1 0" pos="{_fmt([-half, 0, 0])}" {joint}/>')
        xml.append(f'<geom class="yarn" name="yarn{i}" type="capsule" size="{y.radius:g}" '
                   f'fromto="{_fmt([-half, 0, 0, half, 0, 0])}" mass="{mass:g}"/>')
    xml.append("</body>" * y.capsules)
    return "".join(xml)


def scene_xml(spec: SceneSpec | None = None) -> str:
    """The MJCF text of the scene (fork, plate, yarn, table, overhead camera and lights)."""
    sp = spec or SceneSpec()
    p, f, y = sp.plate, sp.fork, sp.yarn
    cx, cy = p.center
    table_top = p.floor_z - 0.02
    cam = [cx, cy, p.floor_z + sp.camera_height]
    return f"""<mujoco model="yarn_pickup">
  <compiler angle="radian"/>
  <option timestep="{sp.timestep:g}" integrator="implicitfast" cone="elliptic" impratio="10"
          noslip_iterations="0"/>
  <visual><global offwidth="{max(640, sp.camera_pixels)}" offheight="{max(480, sp.camera_pixels)}"/>
    <quality shadowsize="1024"/></visual>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <default class="plate"><geom rgba="0.93 0.93 0.90 1" friction="{p.friction:g} 0.005 {y.rolling:g}"
        condim="{y.condim}" priority="1"
        contype="1" conaffinity="1"/></default>
    <default class="fork"><geom rgba="0.15 0.55 0.25 1" friction="{f.friction:g} 0.005 {y.rolling:g}"
        condim="{y.condim}" priority="1"
        contype="2" conaffinity="0"/></default>
    <default class="yarn"><geom rgba="0.85 0.10 0.10 1" friction="{y.friction:g} 0.01 {y.rolling:g}" condim="{y.condim}"
        contype="1" conaffinity="3"/></default>
  </default>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.55 0.42 0.30" rgb2="0.50 0.38 0.27"
             width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="8 8"/>
    <mesh name="fork_head" vertex="{_fmt(f.head_vertices())}"/>
  </asset>
  <worldbody>
    <light pos="{_fmt([cx, cy, 1.0])}" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="{_fmt([cx + 0.4, cy - 0.4, 0.8])}" dir="-0.4 0.4 -0.8" diffuse="0.3 0.3 0.3"/>
    <camera name="overhead" pos="{_fmt(cam)}" xyaxes="1 0 0 0 1 0" fovy="{sp.camera_fovy:g}"/>
    <camera name="side" pos="{_fmt([cx + 0.05, cy - 0.28, p.floor_z + 0.16])}"
            xyaxes="1 0.15 0 0 0.45 0.89" fovy="45"/>
    <geom name="table" type="box" size="0.4 0.4 0.01" pos="{_fmt([cx, cy, table_top - 0.01])}"
          material="table" contype="1" conaffinity="1"/>
    <geom class="plate" name="floor" type="cylinder" size="{_fmt([p.wall_profile[-1][0] + p.wall_thickness, 0.01])}"
          pos="{_fmt([cx, cy, p.floor_z - 0.01])}"/>
    {"".join(_wall_geoms(p))}
    <body name="fork" mocap="true" pos="{_fmt([cx, cy, p.floor_z + 0.1])}">
      {"".join(_fork_geoms(f))}
      <site name="fork_tip" pos="0 0 0" size="0.001"/>
    </body>
    {_yarn_bodies(y)}
  </worldbody>
</mujoco>
"""


def build_model(spec: SceneSpec | None = None) -> Any:
    """The compiled MuJoCo model of `scene_xml(spec)`."""
    from demospace.tasks.errors import require_module

    mujoco = require_module("mujoco")
    sp = spec or SceneSpec()
    m = mujoco.MjModel.from_xml_string(scene_xml(sp))
    for i in range(sp.yarn.capsules):
        b = m.body(f"yarn{i}").id
        m.body_inertia[b] = np.maximum(m.body_inertia[b], 2e-9)
    return m


def derive_plate(demos: Any, floor_band: float = 0.003) -> dict[str, Any]:
    """The plate's centre, floor height and radius from fork demonstrations (N, T, >=3) in
    metres: floor = the mean of each demonstration's lowest tip height; centre and radius = the
    smallest circle enclosing the tip points within `floor_band` of the floor; wall = the
    median distance from the centre of the tips while they climb 7-35 mm above the floor;
    wall_profile = (height above the tip floor, median tip radius) at 2.5-26 mm while climbing
    (`WALL_PROFILE` is this, offset outwards by the prong radius)."""
    from scipy.optimize import minimize

    p = np.asarray(demos, dtype=np.float64)[..., :3]
    z = p[..., 2]
    zmin = z.min(axis=1)
    floor = z < (zmin[:, None] + floor_band)
    pts = p[floor][:, :2]
    start = (pts.min(0) + pts.max(0)) / 2
    res = minimize(lambda c: float(np.linalg.norm(pts - c, axis=1).max()), start, method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-7})
    c = res.x
    climb, prof = [], []
    heights = np.array([2.5, 4, 6, 8, 11, 15, 20, 26]) * 1e-3
    halves = np.array([0.5, 0.75, 1, 1, 1.5, 2, 2.5, 3]) * 1e-3
    for i in range(len(p)):
        last = int(np.flatnonzero(floor[i])[-1])
        seg = p[i, last:]
        sel = (seg[:, 2] > zmin[i] + 0.007) & (seg[:, 2] < zmin[i] + 0.035)
        climb.append(np.linalg.norm(seg[sel, :2] - c, axis=1))
        seg = p[i, max(0, last - 30):]
        h, r = seg[:, 2] - zmin[i], np.linalg.norm(seg[:, :2] - c, axis=1)
        prof.append([r[np.abs(h - hh) < w] for hh, w in zip(heights, halves, strict=True)])
    profile = [(float(hh), float(np.median(np.concatenate([q[j] for q in prof]))))
               for j, hh in enumerate(heights)]
    return {"center_x": float(c[0]), "center_y": float(c[1]), "floor_z": float(zmin.mean()),
            "floor_radius": float(res.fun), "wall_radius": float(np.median(np.concatenate(climb))),
            "wall_profile": profile}
