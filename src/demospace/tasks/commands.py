"""`demospace task ...`: run a task (for now: the yarn pick-up of 3.7) from the command line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from demospace.cli_support import MODEL_HELP, LibraryOpt, parse_floats, user_errors

task_app = typer.Typer(add_completion=False, no_args_is_help=True,
                       help="Tasks in simulation: choose a motion for a situation and test it (3.7).")


@task_app.command("yarn")
def yarn_cmd(
    model: Annotated[Path, typer.Option(help=MODEL_HELP)],
    string: Annotated[str, typer.Option(help="Where the yarn lies: DX,DY,THETA (metres from the plate centre, "
                                             "radians of its long axis), e.g. 0.01,0.02,0.5.")],
    out: Annotated[Path, typer.Option(help="Folder for result.json, motion.csv / motion.json and trial.gif.")],
    method: Annotated[str, typer.Option(help="random, 1nn, search, or all.")] = "all",
    trials: Annotated[int, typer.Option(help="Simulated trials that score each method's motion.")] = 20,
    image: Annotated[Path | None, typer.Option(help="Use this overhead image (PNG/JPEG) instead of rendering one.")]
    = None,
    demos: Annotated[Path | None, typer.Option(help="Demonstrations for 1NN (default: the model's training data).")]
    = None,
    key: Annotated[str | None, typer.Option(help="npz key of --demos.")] = None,
    iterations: Annotated[int, typer.Option(help="Search iterations.")] = 4,
    population: Annotated[int, typer.Option(help="Search candidates per iteration.")] = 8,
    search_trials: Annotated[int, typer.Option(help="Trials per search candidate.")] = 4,
    workers: Annotated[int, typer.Option(help="Processes for the rollouts.")] = 2,
    backend: Annotated[str, typer.Option(help="process or ray.")] = "process",
    seed: Annotated[int, typer.Option(help="Seed of the trials and the search.")] = 0,
    gif: Annotated[bool, typer.Option("--gif/--no-gif", help="Write trial.gif of a successful trial.")] = True,
    arm: Annotated[bool, typer.Option("--arm/--no-arm", help="Also run the chosen motion on the simulated Gen3 "
                                                             "holding the fork (arm_plan.json, result.json's arm).")]
    = False,
    arm_trials: Annotated[int, typer.Option(help="Yarn trials of the motion on the simulated arm (with --arm).")] = 5,
    arm_grip_depth: Annotated[float, typer.Option(help="Where the gripper holds the fork (with --arm): its "
                                                       "fingertips this many metres in from the handle's end; "
                                                       "negative (the default): the fork sits in a holder, the "
                                                       "fingertips that far beyond the handle's end (0.04, on "
                                                       "the bare handle, meets the plate's rim).")]
    = -0.08,
    labels: Annotated[str, typer.Option(help="1NN labels of the demonstrations: geometric (where each sweeps the "
                                              "plate's floor) or simulated (the pose each picks up most often in "
                                              "simulation).")] = "geometric",
    library: LibraryOpt = None,
) -> None:
    """Choose a fork motion that picks up the yarn: observe the plate from above, take the 1NN
    demonstration and/or search the model's latent box in simulation, and score each choice."""
    with user_errors(interrupted="interrupted: nothing written."):
        result = run_yarn(model, parse_floats(string, "--string", 3, example="0.01,0.02,0.5"), out, method, trials,
                          image, demos, key, iterations, population, search_trials, workers, backend, seed, gif,
                          library, arm_trials if arm else None, arm_grip_depth, labels)
        rates = ", ".join(f"{m} {v['success_rate']:.0%}" for m, v in result["methods"].items())
        if "arm" in result:
            a = result["arm"]
            rates += f", on the arm {a['success_rate']:.0%}" if "error" not in a else f" ({a['error']})"
        typer.echo(f"yarn at {result['string']}: success {rates} ({result['rollouts']} rollouts, "
                   f"{result['wall_s']:.0f} s) -> {out}")
        if "refused" in result["motion"]:
            typer.secho(f"warning: {result['motion']['refused']}", fg=typer.colors.YELLOW, err=True)


def run_yarn(model: Path, string: list[float], out: Path, method: str, trials: int, image: Path | None,
             demos: Path | None, key: str | None, iterations: int, population: int, search_trials: int,
             workers: int, backend: str, seed: int, gif: bool, library: Path | None,
             arm_trials: int | None = None, arm_grip_depth: float | None = None,
             label_rule: str = "geometric") -> dict[str, Any]:
    """The `task yarn` command without its printing (see its help); arm_trials (not None): also
    run the chosen motion on the simulated arm that many times (`_run_on_arm`), the fork held
    `arm_grip_depth` in from its handle's end (None: `HOLDER_DEPTH`, the fork in a holder)."""
    import time

    from demospace.io_atomic import atomic_write_json
    from demospace.progress import progress_bar
    from demospace.tasks.errors import TaskError
    from demospace.tasks.pool import RolloutPool
    from demospace.tasks.search import SearchSettings
    from demospace.tasks.solve import METHODS, budget, load_task_model, solve, trial_seeds
    from demospace.tasks.yarn.perception import read_image
    from demospace.tasks.yarn.task import YarnTask

    methods = list(METHODS) if method == "all" else [method]
    if any(m not in METHODS for m in methods):
        raise TaskError(f"--method must be one of {', '.join(METHODS)} or all; got {method!r}.")
    if arm_trials is not None and arm_trials < 1:
        raise TaskError(f"--arm-trials must be a positive number of trials; got {arm_trials}.")
    from demospace.tasks.yarn.labels import LABEL_RULES

    if label_rule not in LABEL_RULES:
        raise TaskError(f"--labels must be one of {', '.join(LABEL_RULES)}; got {label_rule!r}.")
    task = YarnTask(labels=label_rule)
    pose = task.situation(string)
    if arm_trials is not None and arm_grip_depth is not None:
        from demospace.tasks.yarn.arm import fork_tool

        fork_tool(task.spec, arm_grip_depth)  # refuses a bad --arm-grip-depth before any work
    settings = SearchSettings(iterations=iterations, population=population, trials=search_trials, seed=seed).check()
    img = read_image(image) if image is not None else None
    tmodel = load_task_model(model, demos, library, key)
    t0 = time.perf_counter()
    obs, img = task.observe(pose, seed, img)
    out.mkdir(parents=True, exist_ok=True)
    with RolloutPool(task, workers, backend) as pool:  # type: ignore[arg-type]
        # labels the cache lacks (other demonstrations than the shipped ones) are simulated on the pool
        demo_features, labels = task.demo_features(tmodel.demos, pool.run)
        bar = progress_bar(budget(methods, trials, settings), desc="yarn rollouts", unit="rollout")
        choices = solve(pool, task, tmodel, pose, obs.features(), methods, trials, settings, seed, demo_features,
                        bar.update)
        bar.close()
        best = choices.get("search") or choices.get("1nn") or choices["random"]
        limits = tmodel.limit_check(best.path, task.duration)
        # a motion that breaks the entry's validated limits is never written where a robot could take it
        written = [] if limits["failures"] else _write_motion(out, best.path, task.duration)
        if gif:
            ok = next((r for r in (best.results or []) if r.success), None)
            if ok is not None:
                k = (best.results or []).index(ok)
                task.record_gif(best.path, pose, seed * 1000 + k, out / "trial.gif")
                written.append("trial.gif")
        rollouts = pool.rollouts
    from PIL import Image

    Image.fromarray(img).save(out / "overhead.png")
    nn = choices.get("1nn")
    result: dict[str, Any] = {
        "task": "yarn", "model": tmodel.model_id, "latent_box": tmodel.box.to_dict(), "box_note": tmodel.box_note,
        "string": task.describe(pose), "observation": obs.to_dict(), "success_rule": task.success_rule(),
        "trials": trials, "seed": seed, "duration_s": task.duration, "labels": task.labels,
        "nearest_demonstration": None if nn is None else {
            "index": nn.demo, "name": tmodel.names[nn.demo or 0],
            "label": task.describe(labels[nn.demo or 0])},
        "methods": {m: c.to_dict(tmodel.names) for m, c in choices.items()},
        "motion": {"method": best.method, "files": written, "limits": limits},
        "rollouts": rollouts, "wall_s": time.perf_counter() - t0}
    if limits["failures"]:
        result["motion"]["refused"] = ("the chosen motion breaks the library entry's limits: "
                                       f"{'; '.join(limits['failures'])}; motion.csv / motion.json are not "
                                       "written and the arm does not run it.")
    if arm_trials is not None and limits["failures"]:
        result["arm"] = {"error": result["motion"]["refused"]}
    elif arm_trials is not None:
        result["arm"] = _run_on_arm(task, best.path, pose, trial_seeds(arm_trials, seed), out, arm_grip_depth)
        result["motion"]["files"] = [*written, *(["arm_plan.json"] if "error" not in result["arm"] else [])]
        result["wall_s"] = time.perf_counter() - t0
    atomic_write_json(out / "result.json", result)
    return result


def _run_on_arm(task: Any, path: Any, pose: Any, seeds: list[int], out: Path,
                grip_depth: float | None) -> dict[str, Any]:
    """The chosen motion on the simulated Gen3 (`tasks.yarn.arm.arm_trials`): its JointTrajectory
    to OUT/arm_plan.json and the report for result.json; a motion the arm cannot run is reported
    there as {"error": ...} (the methods' results are still written)."""
    from demospace.errors import DemospaceError
    from demospace.robot.export import write_json
    from demospace.tasks.yarn.arm import HOLDER_DEPTH, arm_trials, fork_tool

    try:
        tool = fork_tool(task.spec, HOLDER_DEPTH if grip_depth is None else grip_depth)
        report = arm_trials(path, pose, seeds, spec=task.spec, bend_sd=task.bend_sd, tool=tool)
        write_json(report.plan, out / "arm_plan.json")
    except DemospaceError as exc:  # TaskError / RobotError: one line
        return {"error": str(exc)}
    return report.to_dict()


def _write_motion(out: Path, path: Any, duration: float) -> list[str]:
    """The chosen motion as CSV and JSON (t in s, then x, y, z in m and rw, rx, ry, rz)."""
    import numpy as np

    from demospace.data.channels import POSE_CHANNELS
    from demospace.io_atomic import atomic_write_bytes, atomic_write_json

    p = np.asarray(path, dtype=np.float64)
    t = np.linspace(0.0, duration, len(p))
    rows = [",".join(["t", *POSE_CHANNELS])] + [",".join(f"{v:.6g}" for v in (ti, *pi)) for ti, pi in zip(t, p,
                                                                                                        strict=True)]
    atomic_write_bytes(out / "motion.csv", ("\n".join(rows) + "\n").encode())
    atomic_write_json(out / "motion.json", {"units": "s, m, unit quaternion (rw, rx, ry, rz)",
                                            "frame": "fork demonstrations (plate scene)",
                                            "channels": ["t", *POSE_CHANNELS], "t": t.tolist(), "poses": p.tolist()})
    return ["motion.csv", "motion.json"]


def register(app: typer.Typer) -> None:
    app.add_typer(task_app, name="task")
