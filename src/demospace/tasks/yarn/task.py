"""The yarn pick-up task (3.7): scene + overhead observation + success test, for the task layer.

`YarnTask` is small and picklable (its simulator is built on first use in each process), so
a `RolloutPool` can ship it to worker processes. A situation is a `StringPose`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demospace.tasks.errors import TaskError
from demospace.tasks.yarn.labels import LABEL_RULES, LabelCache, cached_labels, demo_labels, label_features
from demospace.tasks.yarn.perception import StringObservation, observe_image, render_overhead
from demospace.tasks.yarn.scene import SceneSpec
from demospace.tasks.yarn.sim import SUCCESS_HEIGHT, RolloutResult, StringPose, YarnSim


@dataclass
class YarnTask:
    """Pick a piece of yarn off a plate with a fork (see the module docstring)."""

    spec: SceneSpec = field(default_factory=SceneSpec)
    duration: float = 4.0  # seconds for the fork path (demonstrations and decoded motions alike)
    bend_sd: float = 0.35  # sd of the yarn's random resting angles (rad)
    #: the 1NN labels: "geometric" (where each demonstration sweeps the floor; `labels.demo_string_pose`)
    #: or "simulated" (the candidate pose each picks up most often in simulation); docs/BENCHMARKS.md
    labels: str = "geometric"
    name: str = "yarn"
    _sim: YarnSim | None = field(default=None, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_sim"] = None
        return state

    @property
    def sim(self) -> YarnSim:
        if self._sim is None:
            self._sim = YarnSim(self.spec, bend_sd=self.bend_sd)
        return self._sim

    def situation(self, values: Any) -> StringPose:
        """A checked string pose from (dx, dy, theta)."""
        vals = [float(v) for v in values]
        if len(vals) != 3:
            raise TaskError(f"a string pose is three numbers DX,DY,THETA (m, m, rad); got {len(vals)}.")
        return StringPose(*vals).check(self.spec)

    def describe(self, pose: StringPose) -> dict[str, Any]:
        return {"dx_m": pose.dx, "dy_m": pose.dy, "theta_rad": pose.theta}

    def observe(self, pose: StringPose, seed: int = 0, image: np.ndarray | None = None
                ) -> tuple[StringObservation, np.ndarray]:
        """The observation of a scene with the yarn at `pose` (rendered, unless `image` is given)."""
        if image is None:
            sim = self.sim
            sim.place_yarn(pose, np.random.default_rng(seed))
            sim.mujoco.mj_forward(sim.m, sim.d)
            image = render_overhead(sim)
        return observe_image(image, self.spec), image

    def demo_features(self, demos: Any, run: Callable[[list[Any]], list[Any]] | None = None,
                      cache: LabelCache | None = None) -> tuple[np.ndarray, list[StringPose]]:
        """(N, 4) features of the demonstrations' string labels, and the labels, by the rule
        `self.labels`: geometric (computed from the paths), or simulated (from the cache where
        known, else rolled out with `run`, e.g. a pool's `run`, default: in this process, and cached)."""
        if self.labels not in LABEL_RULES:
            raise TaskError(f"labels must be one of {', '.join(LABEL_RULES)}; got {self.labels!r}.")
        if self.labels == "geometric":
            labels = demo_labels(demos, self.spec.plate.center)
        else:
            labels, _ = cached_labels(demos, self.spec, run or self.run_serial, cache)
        return label_features(labels), labels

    def run_serial(self, jobs: list[Any]) -> list[Any]:
        """Roll (path, pose, seed) jobs out one after the other in this process."""
        return [self.rollout(*job) for job in jobs]

    def rollout(self, path: Any, pose: StringPose, seed: int) -> RolloutResult:
        return self.sim.rollout(path, pose, seed, duration=self.duration)

    def record(self, path: Any, pose: StringPose, seed: int, size: int = 240
               ) -> tuple[RolloutResult, list[np.ndarray], list[float]]:
        """Roll one trial out, rendering the side camera 25 times per simulated second: the
        result, the frames and their times (s from the start of the settle)."""
        sim = self.sim
        frames: list[np.ndarray] = []
        times: list[float] = []
        try:
            renderer = sim.mujoco.Renderer(sim.m, size, int(size * 4 / 3))
        except Exception as exc:
            raise TaskError(f"cannot render the trial ({exc}); rendering needs EGL (Debian: libegl1 "
                            "libgl1-mesa-dri).") from None

        def grab(s: YarnSim, t: float) -> None:
            renderer.update_scene(s.d, camera="side")
            frames.append(renderer.render().copy())
            times.append(t)

        with renderer:
            res = sim.rollout(path, pose, seed, duration=self.duration, frames=grab)
        return res, frames, times

    def record_gif(self, path: Any, pose: StringPose, seed: int, out: str | Path, size: int = 240) -> RolloutResult:
        """Roll one trial out and write it as an animated GIF from the side camera (and return the result)."""
        from PIL import Image

        res, frames, _ = self.record(path, pose, seed, size)
        images = [Image.fromarray(f) for f in frames[::2]]
        images[0].save(out, save_all=True, append_images=images[1:], duration=80, loop=0)
        return res

    @staticmethod
    def success_rule() -> str:
        return f"the yarn's centre of mass ends more than {1e3 * SUCCESS_HEIGHT:.0f} mm above the plate floor"


def spread_poses(n: int = 9, radius: float = 0.035) -> list[StringPose]:
    """`n` fixed string poses spread over the plate: the centre and rings around it, angles
    turning by 3 pi / n + 0.3 from one to the next (so neighbours differ in angle too)."""
    poses = [StringPose(0.0, 0.0, 0.0)]
    for k in range(1, n):
        phi = 2 * math.pi * (k - 1) / (n - 1)
        r = radius if k % 2 else 0.6 * radius
        theta = ((3 * math.pi / n) * k + 0.3 + math.pi / 2) % math.pi - math.pi / 2
        poses.append(StringPose(round(r * math.cos(phi), 4), round(r * math.sin(phi), 4), round(theta, 4)))
    return poses[:n]
