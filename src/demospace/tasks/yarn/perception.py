"""The overhead picture of the plate and where the yarn lies in it (dissertation 3.7, Fig. 3.13).

A camera looks straight down at the plate (the Gen3's wrist camera in the pose of Fig. 3.8a;
here the scene's `overhead` camera, `SceneSpec.camera_height` above the floor). Colour
segmentation finds the plate (bright, unsaturated pixels) and, inside it, the yarn (saturated
red pixels); a 2-D Gaussian fitted to the yarn pixels gives the string configuration: its mean
pixel and the sine and cosine of twice the angle of its major axis (twice, so that a string
turned by pi looks the same). Pixels map to plate coordinates through the pinhole model of the
camera (image right = +x, image up = +y of the demonstration frame, at the height of the yarn).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demospace.tasks.errors import TaskError
from demospace.tasks.yarn.scene import SceneSpec

#: fewest pixels that count as a visible plate / a visible yarn
MIN_PLATE_PIXELS = 500
MIN_YARN_PIXELS = 15
#: length (m) that one unit of the position features stands for in the nearest-neighbour
#: distance: a 3 cm shift weighs as much as turning the string by 30 degrees (2*theta by 60)
FEATURE_LENGTH = 0.03


@dataclass(frozen=True)
class StringObservation:
    """What the overhead image says about the yarn."""

    pixel: tuple[float, float]  # mean (column, row) of the yarn pixels
    center: tuple[float, float]  # the same in metres from the plate centre (x, y)
    angle: float  # major-axis angle in the plate frame (rad, in (-pi/2, pi/2])
    pixels: int  # yarn pixels found

    def features(self) -> np.ndarray:
        """The 4 nearest-neighbour features: centre / FEATURE_LENGTH, sin 2 theta, cos 2 theta."""
        return string_features(self.center[0], self.center[1], self.angle)

    def to_dict(self) -> dict[str, Any]:
        return {"pixel": list(self.pixel), "center_m": list(self.center), "angle_rad": self.angle,
                "yarn_pixels": self.pixels, "features": self.features().tolist()}


def string_features(dx: float, dy: float, theta: float) -> np.ndarray:
    """Features of a string pose: (dx, dy) / FEATURE_LENGTH, sin 2 theta, cos 2 theta."""
    return np.array([dx / FEATURE_LENGTH, dy / FEATURE_LENGTH, math.sin(2 * theta), math.cos(2 * theta)])


def render_overhead(sim: Any) -> np.ndarray:
    """The overhead camera's RGB image (H, W, 3) uint8 of the scene's current state, with the
    fork moved out of view (it is raised above the camera)."""
    mujoco = sim.mujoco
    spec: SceneSpec = sim.spec
    saved = sim.d.mocap_pos.copy()
    sim.d.mocap_pos[0] = [spec.plate.center[0], spec.plate.center[1], spec.plate.floor_z + 5.0]
    mujoco.mj_forward(sim.m, sim.d)
    n = spec.camera_pixels
    try:
        with mujoco.Renderer(sim.m, n, n) as renderer:
            renderer.update_scene(sim.d, camera="overhead")
            img = renderer.render().copy()
    except Exception as exc:  # no OpenGL context: EGL/OSMesa missing
        raise TaskError(f"cannot render the overhead image ({exc}); rendering needs EGL (Debian: libegl1 "
                        "libgl1-mesa-dri) or MUJOCO_GL=osmesa with libosmesa6.") from None
    finally:
        sim.d.mocap_pos[:] = saved
        mujoco.mj_forward(sim.m, sim.d)
    return img


def read_image(path: str | Path) -> np.ndarray:
    """An RGB image file as (H, W, 3) uint8, or a one-line TaskError."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise TaskError(f"{p}: no such image file.")
    try:
        with Image.open(p) as im:
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise TaskError(f"{p}: not a readable image ({exc}); pass a PNG or JPEG of the overhead view.") from None


def _hsv(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rgb = img.astype(np.float64) / 255.0
    mx, mn = rgb.max(-1), rgb.min(-1)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return sat, mx, (r - np.maximum(g, b))


def segment(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
    """Masks of the plate and of the yarn inside it, and the plate's circle (column, row, radius px)."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 16 or img.shape[1] < 16:
        raise TaskError(f"the overhead image must be an RGB picture of at least 16 x 16 pixels; got shape {img.shape}.")
    sat, val, redness = _hsv(img[..., :3])
    plate = (sat < 0.15) & (val > 0.75)
    if plate.sum() < MIN_PLATE_PIXELS:
        raise TaskError(f"no plate in the overhead image: {int(plate.sum())} bright, unsaturated pixels "
                        f"(need {MIN_PLATE_PIXELS}). Point the camera at the plate from above.")
    rows, cols = np.nonzero(plate)
    cr, cc = rows.mean(), cols.mean()
    # the plate floor is a disc (partly hidden by the yarn): its radius from the farthest floor pixels
    radius = float(np.percentile(np.hypot(rows - cr, cols - cc), 99.5))
    rr, colgrid = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    inside = np.hypot(rr - cr, colgrid - cc) <= radius
    yarn = inside & (sat > 0.5) & (redness > 0.3)
    return plate, yarn, (float(cc), float(cr), radius)


def fit_gaussian(mask: np.ndarray) -> tuple[float, float, float]:
    """Mean column, mean row and major-axis angle (image frame, rad) of the pixels of a mask."""
    rows, cols = np.nonzero(mask)
    c, r = cols.astype(np.float64), rows.astype(np.float64)
    mc, mr = c.mean(), r.mean()
    cov = np.cov(np.stack([c - mc, r - mr]))
    angle = 0.5 * math.atan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])
    return float(mc), float(mr), angle


def pixel_to_plate(col: float, row: float, spec: SceneSpec, shape: tuple[int, int]) -> tuple[float, float]:
    """A pixel (column, row) -> metres from the plate centre, at the height of the yarn's top."""
    h, w = shape
    depth = spec.camera_height - 2 * spec.yarn.radius
    f = (h / 2) / math.tan(math.radians(spec.camera_fovy) / 2)
    return ((col + 0.5 - w / 2) / f * depth, -(row + 0.5 - h / 2) / f * depth)


def observe_image(img: np.ndarray, spec: SceneSpec | None = None) -> StringObservation:
    """Where the yarn lies, from an overhead image (see the module docstring)."""
    sp = spec or SceneSpec()
    _, yarn, _ = segment(img)
    n = int(yarn.sum())
    if n < MIN_YARN_PIXELS:
        raise TaskError(f"no yarn on the plate in the overhead image: {n} red pixels inside the plate "
                        f"(need {MIN_YARN_PIXELS}).")
    col, row, angle_img = fit_gaussian(yarn)
    x, y = pixel_to_plate(col, row, sp, (img.shape[0], img.shape[1]))
    angle = -angle_img  # image rows run down, the plate's y runs up
    angle = (angle + math.pi / 2) % math.pi - math.pi / 2
    return StringObservation((col, row), (x, y), float(angle), n)


def angle_difference(a: float, b: float) -> float:
    """|a - b| for undirected axes (mod pi), in [0, pi/2]."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)
