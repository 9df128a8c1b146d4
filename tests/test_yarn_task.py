"""The yarn pick-up task (3.7): scene, rollouts, perception, labels, 1NN, search, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from demospace.latent_box import LatentBox  # noqa: E402
from demospace.tasks.errors import TaskError  # noqa: E402
from demospace.tasks.pool import RolloutPool  # noqa: E402
from demospace.tasks.search import SearchSettings, cem_search  # noqa: E402
from demospace.tasks.solve import nearest, trial_seeds  # noqa: E402
from demospace.tasks.yarn.labels import (  # noqa: E402
    BACKS,
    FLOOR_BAND,
    LABEL_SEEDS,
    LATERALS,
    SHIPPED,
    LabelCache,
    cached_labels,
    demo_labels,
    label_candidates,
    label_features,
)
from demospace.tasks.yarn.perception import (  # noqa: E402
    angle_difference,
    observe_image,
    read_image,
    render_overhead,
    segment,
)
from demospace.tasks.yarn.scene import PLATE_CENTER, TIP_FLOOR_Z, SceneSpec, derive_plate  # noqa: E402
from demospace.tasks.yarn.sim import StringPose, YarnSim, check_path, principal_angle  # noqa: E402
from demospace.tasks.yarn.task import YarnTask, spread_poses  # noqa: E402


def lift_path(dx: float = 0.0, dy: float = 0.0, steps: int = 50) -> np.ndarray:
    """The fork, tines down (its +Z, along the prongs to the tip, pointing down), straight up from
    3 cm above the floor, away from any yarn: never a pick-up."""
    c = np.array(PLATE_CENTER)
    p = np.zeros((steps, 7))
    p[:, 0], p[:, 1] = c[0] + dx, c[1] + dy
    p[:, 2] = np.linspace(TIP_FLOOR_Z + 0.03, TIP_FLOOR_Z + 0.12, steps)
    p[:, 4] = 1.0  # half a turn about x
    return p


@pytest.fixture(scope="module")
def sim() -> YarnSim:
    return YarnSim()


@pytest.fixture(scope="module")
def renders(sim: YarnSim) -> bool:
    try:
        sim.place_yarn(StringPose(0, 0, 0), np.random.default_rng(0))
        render_overhead(sim)
    except TaskError as exc:
        pytest.skip(f"no offscreen rendering here: {exc}")
    return True


# --- scene ----------------------------------------------------------------------------------
def test_plate_constants_follow_the_fork_data(fork: np.ndarray) -> None:
    got = derive_plate(fork)
    spec = SceneSpec()
    assert got["center_x"] == pytest.approx(PLATE_CENTER[0], abs=5e-4)
    assert got["center_y"] == pytest.approx(PLATE_CENTER[1], abs=5e-4)
    assert got["floor_z"] == pytest.approx(TIP_FLOOR_Z, abs=2e-4)
    # the wall (floor fillet to rim) spans where the tips climb it
    radii = [r for r, _ in spec.plate.wall_profile]
    assert min(radii) <= got["wall_radius"] <= max(radii)
    assert spec.plate.floor_radius <= got["floor_radius"]


def test_a_demonstration_steps_stably(sim: YarnSim, fork: np.ndarray) -> None:
    for seed in range(2):
        res = sim.rollout(fork[0], StringPose(0.02, 0.03, 0.4), seed)
        assert res.stable and math.isfinite(res.height)
        assert res.lowest_capsule > -0.001  # nothing sank through the floor


def test_yarn_rests_where_it_is_placed(sim: YarnSim) -> None:
    """Without contact the yarn stays on the floor at its pose (no popping, no drift)."""
    res = sim.rollout(lift_path(0.06, -0.04), StringPose(-0.02, 0.01, 1.0), 3)
    assert res.stable and not res.success
    pts = sim.yarn_points()
    assert np.all(np.abs(pts[:, 2] - sim.floor_z - sim.spec.yarn.radius) < 0.001)
    centre = pts[:, :2].mean(0) - sim.center
    assert np.hypot(*(centre - [-0.02, 0.01])) < 0.005


@pytest.mark.parametrize("seed", range(3))
def test_a_straight_up_lift_never_succeeds(sim: YarnSim, seed: int) -> None:
    assert not sim.rollout(lift_path(), StringPose(0.0, 0.0, 0.3), seed).success


def test_bad_paths_and_poses_are_one_line_errors() -> None:
    spec = SceneSpec()
    with pytest.raises(TaskError, match="off the plate"):
        StringPose(0.2, 0.0, 0.0).check(spec)
    with pytest.raises(TaskError, match="finite"):
        StringPose(float("nan"), 0.0, 0.0).check(spec)
    with pytest.raises(TaskError, match=r"\(T, 7\)"):
        check_path(np.zeros((5, 3)))
    with pytest.raises(TaskError, match="zero quaternion"):
        check_path(np.zeros((5, 7)))


def test_check_path_keeps_one_quaternion_hemisphere() -> None:
    p = lift_path(steps=4)
    p[2, 3:] *= -1  # the same rotation, the other sign
    np.testing.assert_allclose(check_path(p)[:, 3:], lift_path(steps=4)[:, 3:])


# --- perception -----------------------------------------------------------------------------
@pytest.mark.parametrize("pose", [StringPose(0.0, 0.0, 0.0), StringPose(0.03, -0.02, 0.7),
                                  StringPose(-0.04, 0.03, 2.0), StringPose(0.05, 0.0, -1.2)])
def test_perception_recovers_known_string_poses(sim: YarnSim, renders: bool, pose: StringPose) -> None:
    sim.place_yarn(pose, np.random.default_rng(7))
    sim.mujoco.mj_forward(sim.m, sim.d)
    pts = sim.yarn_points()[:, :2] - sim.center  # where the yarn lies (a shape that would reach the
    obs = observe_image(render_overhead(sim), sim.spec)  # fillet is moved in, so compare with it)
    assert np.hypot(*(np.array(obs.center) - pts.mean(0))) < 0.003
    assert math.degrees(angle_difference(obs.angle, principal_angle(pts))) < 3.0
    if np.hypot(pose.dx, pose.dy) < 0.03:
        assert np.hypot(obs.center[0] - pose.dx, obs.center[1] - pose.dy) < 0.003
        assert math.degrees(angle_difference(obs.angle, pose.theta)) < 3.0


def test_perception_errors(renders: bool, sim: YarnSim, tmp_path: Path) -> None:
    with pytest.raises(TaskError, match="no plate"):
        observe_image(np.zeros((120, 120, 3), np.uint8))
    sim.place_yarn(StringPose(0.0, 0.0, 0.0), np.random.default_rng(0))
    sim.d.qpos[sim.root_q:sim.root_q + 3] = [0.0, 0.0, -1.0]  # the yarn far below the table
    sim.mujoco.mj_forward(sim.m, sim.d)
    with pytest.raises(TaskError, match="no yarn"):
        observe_image(render_overhead(sim))
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(TaskError, match="not a readable image"):
        read_image(bad)
    with pytest.raises(TaskError, match="no such image"):
        read_image(tmp_path / "missing.png")


def test_segmentation_keeps_only_yarn_inside_the_plate(renders: bool, sim: YarnSim) -> None:
    sim.place_yarn(StringPose(0.0, 0.0, 0.0), np.random.default_rng(0))
    sim.mujoco.mj_forward(sim.m, sim.d)
    img = render_overhead(sim).copy()
    img[:12, :12] = [230, 20, 20]  # a red blob on the table, outside the plate
    _, yarn, (cc, cr, radius) = segment(img)
    assert not yarn[:12, :12].any() and yarn.sum() > 100
    assert radius > 0.3 * img.shape[0]


# --- labels, 1NN, search ----------------------------------------------------------------------
def test_label_candidates_lie_on_the_floor_across_the_sweep_end(fork: np.ndarray) -> None:
    spec = SceneSpec()
    for demo in fork[::40]:
        cands = label_candidates(demo, spec)
        assert len(cands) == len(BACKS) * len(LATERALS)
        z = demo[:, 2]
        end = int(np.flatnonzero(z < z.min() + FLOOR_BAND)[-1])
        heading = demo[end, :2] - demo[end - 15, :2]
        for c in cands:
            c.check(spec)  # on the floor
            across = math.atan2(heading[1], heading[0]) + math.pi / 2
            assert angle_difference(2 * c.theta, 2 * across) < 1e-6
    feats = label_features(demo_labels(fork))  # the geometric rule, for comparison
    assert feats.shape == (len(fork), 4) and np.all(np.isfinite(feats))


def test_shipped_labels_are_current_for_the_fork_data(fork: np.ndarray) -> None:
    """benchmarks/yarn_labels.py wrote them for this scene and rule: rerun it if this fails."""
    found = LabelCache(shipped=SHIPPED).lookup(fork, SceneSpec())
    assert all(f is not None for f in found), "rerun benchmarks/yarn_labels.py"
    wins = np.array([f[1] for f in found if f is not None])
    assert wins.mean() > 0.25  # the labels are poses the demonstrations do pick up


def test_labels_are_simulated_once_and_then_cached(fork: np.ndarray, tmp_path: Path) -> None:
    task = YarnTask()
    cache = LabelCache(tmp_path, shipped=None)
    calls: list[int] = []

    def run(jobs: list) -> list:
        calls.append(len(jobs))
        return task.run_serial(jobs)

    demo = fork[192:193]
    first, wins = cached_labels(demo, task.spec, run, cache)
    assert calls == [len(BACKS) * len(LATERALS) * len(LABEL_SEEDS)]
    assert first[0] in label_candidates(demo[0], task.spec) and 0 <= wins[0] <= len(LABEL_SEEDS)
    again, _ = cached_labels(demo, task.spec, run, cache)
    assert again == first and len(calls) == 1  # from the cache file, no rollouts
    assert cache.lookup(demo, SceneSpec(timestep=0.0005)) == [None]  # another scene: not reused


def test_label_rules_geometric_by_default_simulated_from_the_cache(fork: np.ndarray) -> None:
    """The default 1NN labels are the geometric rule's, computed without a rollout; the simulated
    rule reads the shipped cache (no rollout either, for the fork data); any other rule is refused."""
    def no_rollouts(jobs: list) -> list:
        raise AssertionError(f"{len(jobs)} rollouts asked for")

    demos = fork[::30]
    feats, labels = YarnTask().demo_features(demos, no_rollouts)
    assert labels == demo_labels(demos) and np.array_equal(feats, label_features(labels))
    sim_feats, sim_labels = YarnTask(labels="simulated").demo_features(demos, no_rollouts)
    shipped = LabelCache(shipped=SHIPPED).lookup(demos, SceneSpec())
    assert sim_labels == [f[0] for f in shipped if f is not None] and sim_feats.shape == feats.shape
    with pytest.raises(TaskError, match="labels must be one of geometric, simulated; got 'nearest'"):
        YarnTask(labels="nearest").demo_features(demos, no_rollouts)


def test_nearest_returns_the_demonstration_with_the_nearest_label() -> None:
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(30, 4))
    for k in (0, 7, 29):
        assert nearest(feats[k] + 1e-3, feats) == k
    with pytest.raises(TaskError):
        nearest(np.zeros(3), feats)


def test_search_stays_in_the_box_and_improves_a_poor_seed() -> None:
    box = LatentBox((-1.0, -2.0, 0.0), (1.0, 2.0, 3.0))
    target = np.array([0.6, -1.2, 2.4])
    seen: list[np.ndarray] = []

    def evaluate(zs: np.ndarray, seeds: np.ndarray) -> np.ndarray:
        seen.append(zs.copy())
        noise = np.random.default_rng(int(seeds[0])).normal(0, 0.02, (len(zs), len(seeds)))
        return np.clip(np.exp(-np.sum((zs - target) ** 2, 1))[:, None] + noise, 0, 1)

    poor = np.array([-0.9, 1.8, 0.1])
    st = SearchSettings(iterations=6, population=10, trials=2, init_std=0.3, seed=3)
    res = cem_search(evaluate, box, poor, st)
    zs = np.concatenate(seen)
    assert np.all(box.contains(zs))
    assert np.linalg.norm(res.z - target) < 0.5 * np.linalg.norm(poor - target)
    assert res.rollouts == st.rollouts
    again = cem_search(evaluate, box, poor, st)
    np.testing.assert_array_equal(again.z, res.z)  # seeded: reproducible


def test_pool_results_do_not_depend_on_the_worker_count() -> None:
    task = YarnTask()
    jobs = [(lift_path(0.01 * k), StringPose(0.0, 0.0, 0.3), s) for k, s in [(0, 0), (1, 1), (2, 2)]]
    with RolloutPool(task, 1) as one, RolloutPool(task, 2) as two:
        a, b = one.run(jobs), two.run(jobs)
    assert [r.height for r in a] == [r.height for r in b]


def test_spread_poses_lie_on_the_plate_and_differ() -> None:
    poses = spread_poses()
    assert len(poses) == 9 and len({(p.dx, p.dy) for p in poses}) == 9
    spec = SceneSpec()
    for p in poses:
        p.check(spec)


def test_trial_seeds_are_below_the_search_seeds() -> None:
    assert max(trial_seeds(1000, 999)) < 1_000_000 <= min(LABEL_SEEDS)
    with pytest.raises(TaskError):
        trial_seeds(0, 0)
    with pytest.raises(TaskError, match="from 0 to 999"):
        trial_seeds(20, 2000)  # would reach the label seeds


# --- CLI ------------------------------------------------------------------------------------
def _cli(*args: str) -> tuple[int, str]:
    from typer.testing import CliRunner

    from demospace.cli import app

    res = CliRunner().invoke(app, list(args))
    return res.exit_code, res.output


def test_cli_refuses_a_string_off_the_plate(fork_model: Path, tmp_path: Path) -> None:
    code, out = _cli("task", "yarn", "--model", str(fork_model), "--string", "0.3,0,0", "--out", str(tmp_path / "o"))
    assert code == 2 and "off the plate" in out and "Traceback" not in out


def test_cli_refuses_a_model_without_a_latent_box(fork_model: Path, tmp_path: Path) -> None:
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(fork_model, bare)
    metrics = json.loads((bare / "metrics.json").read_text())
    metrics.pop("latent", None)
    (bare / "metrics.json").write_text(json.dumps(metrics))
    code, out = _cli("task", "yarn", "--model", str(bare), "--string", "0,0,0", "--out", str(tmp_path / "o"))
    assert code == 2 and "no latent box" in out


def test_cli_refuses_an_unknown_label_rule(fork_model: Path, tmp_path: Path) -> None:
    code, out = _cli("task", "yarn", "--model", str(fork_model), "--string", "0,0,0", "--labels", "best",
                     "--out", str(tmp_path / "o"))
    assert code == 2 and "--labels must be one of geometric, simulated; got 'best'" in out
    assert not (tmp_path / "o").exists()


def test_cli_refuses_an_unreadable_image(fork_model: Path, tmp_path: Path) -> None:
    img = tmp_path / "overhead.png"
    img.write_text("garbage")
    code, out = _cli("task", "yarn", "--model", str(fork_model), "--string", "0,0,0", "--image", str(img),
                     "--out", str(tmp_path / "o"))
    assert code == 2 and "not a readable image" in out


def test_cli_runs_every_method_and_writes_its_files(fork_model: Path, tmp_path: Path, renders: bool) -> None:
    out = tmp_path / "yarn"
    code, text = _cli("task", "yarn", "--model", str(fork_model), "--string", "0.0,0.03,0.3", "--out", str(out),
                      "--trials", "2", "--iterations", "1", "--population", "3", "--search-trials", "1",
                      "--workers", "1")
    assert code == 0, text
    res = json.loads((out / "result.json").read_text())
    assert set(res["methods"]) == {"random", "1nn", "search"} and res["labels"] == "geometric"
    assert res["rollouts"] == 3 * 2 + SearchSettings(iterations=1, population=3, trials=1).rollouts
    box = LatentBox(tuple(res["latent_box"]["lower"]), tuple(res["latent_box"]["upper"]))
    assert box.contains(np.array(res["methods"]["search"]["z"]))
    assert res["observation"]["center_m"] == pytest.approx([0.0, 0.03], abs=0.003)
    motion = np.loadtxt(out / "motion.csv", delimiter=",", skiprows=1)
    assert motion.shape[1] == 8 and np.all(np.diff(motion[:, 0]) > 0)
    assert (out / "overhead.png").is_file()
    assert res["motion"]["limits"]["checked"] is False  # a model folder: no validated limits to hold it to


def test_a_chosen_motion_is_held_to_the_entrys_limits(fork_model: Path) -> None:
    from demospace.library import SafetyLimits
    from demospace.tasks.solve import load_task_model

    tmodel = load_task_model(fork_model)
    path = tmodel.demos[0]
    x = path[:, 0]
    tmodel.limits = SafetyLimits(workspace={"x": (float(x.min()) - 0.01, float(x.max()) + 0.01)})
    assert tmodel.limit_check(path, 5.0) == {"checked": True, "failures": [], "limits": tmodel.limits.describe()}
    tmodel.limits = SafetyLimits(workspace={"x": (float(x.min()) - 0.01, float(np.median(x)))})
    assert any("leaves the workspace" in f for f in tmodel.limit_check(path, 5.0)["failures"])
    speed = float(np.linalg.norm(np.diff(path[:, :3], axis=0), axis=1).sum()) / 5.0
    tmodel.limits = SafetyLimits(max_speed=100 * speed, duration=5.0)
    assert tmodel.limit_check(path, 5.0)["failures"] == []
    assert "shorter than the 5 s" in tmodel.limit_check(path, 4.0)["failures"][0]  # played faster than validated


def test_a_scripted_scoop_succeeds_where_a_far_yarn_fails(sim: YarnSim, fork: np.ndarray) -> None:
    """Demonstration 25 scoops a yarn lying across the end of its floor sweep, 12 mm before it
    (its simulated label; 8 of 8 seeds when this was written), and never one on the opposite
    side of the plate."""
    pose = StringPose(0.004249, 0.060848, -0.0008)
    near = [sim.rollout(fork[25], pose, s).success for s in range(8)]
    far = [sim.rollout(fork[25], StringPose(-pose.dx, -pose.dy, pose.theta), s).success for s in range(3)]
    assert sum(near) >= 6 and not any(far)
