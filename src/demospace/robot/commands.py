"""`demospace robot ...`: plan and simulate from the command line (thin: parse, call, print).

Registered by `demospace.cli` through `register(app)`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

from demospace.cli_support import MODEL_HELP, LibraryOpt, parse_floats, parse_latent, user_errors
from demospace.robot.errors import RobotError

if TYPE_CHECKING:
    from demospace.robot.model import LimitSet
    from demospace.robot.retime import Boundary

robot_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="Run decoded motions on a (simulated) Kinova Gen3: IK, retiming, simulation, export.")


def _model_source(source: Path, z: str | None, library: Path | None) -> tuple[Any, Any, list[float], dict[str, Any]]:
    """(ModelSource, TrainedModel, latent, plan source record) of a model name or an explorer export."""
    from demospace.explore.exports import is_export, read_export
    from demospace.library.source import load_source

    if is_export(source):
        if z is not None:
            raise RobotError(f"--z: {source} is an explorer export and carries its own latent; drop --z.")
        src, latent = read_export(source, library)
        _, trained = load_source(src)
        record: dict[str, Any] = {"export": str(source.absolute())}
        zz = [float(v) for v in latent]
    else:
        src, trained = load_source(source, library)
        record = {}
        zz = parse_latent(z, trained.latent_dim) if z else [0.0] * trained.latent_dim
    record.update(model=src.model_id, model_folder=str(src.model_folder.absolute()), family=trained.family, z=zz,
                  box=src.box.to_dict(), box_validated=src.validated)
    return src, trained, zz, record


@robot_app.command("plan")
def plan_cmd(
    source: Annotated[Path, typer.Argument(help=f"{MODEL_HELP} Also an explorer export (.json / .csv: model and "
                                                "latent), or a pose dataset file (use --index).")],
    z: Annotated[str | None, typer.Option(help="Latent values, comma-separated (models).")] = None,
    library: LibraryOpt = None,
    allow_outside_box: Annotated[bool, typer.Option(
        "--allow-outside-box", help="Plan a latent outside the entry's validated box (recorded in the plan; the "
                                    "entry's trajectory limits still apply).")] = False,
    index: Annotated[int, typer.Option(help="Demonstration to plan when SOURCE is a dataset.")] = 0,
    c_warp: Annotated[float, typer.Option("--c-warp", help="Time-warping budget (0: uniform, inf: none).")] = 0.05,
    grid: Annotated[int, typer.Option(help="Retiming grid points.")] = 100,
    boundary: Annotated[str, typer.Option(help="rest (start and stop at rest) or free (the motion starts and "
                                               "ends moving).")] = "rest",
    limits: Annotated[str, typer.Option(help="driver (Kinova's ROS 2 driver: speed and acceleration) or "
                                             "dissertation (A.11.2 speeds, no acceleration limit).")] = "driver",
    speed_scale: Annotated[float, typer.Option(help="Fraction of the joint speed limits to use (0, 1].")] = 1.0,
    accel_scale: Annotated[float, typer.Option(help="Fraction of the joint acceleration limits to use (0, 1].")] = 1.0,
    clearance: Annotated[float, typer.Option(help="Smallest distance between arm, tool and table (mm).")] = 10.0,
    collision: Annotated[bool, typer.Option("--collision/--no-collision",
                                            help="Check self and table collisions along the path. With "
                                                 "--no-collision the plan is written unchecked; a later export "
                                                 "of the file (Plan.load, then save, refit, CSV, goal, bag) "
                                                 "checks it at the default 10 mm.")] = True,
    center: Annotated[str | None, typer.Option(help="Place the path's centre here, base frame x,y,z (m).")] = None,
    yaw: Annotated[float, typer.Option(help="Heading of the demonstration frame about the vertical (deg).")] = -90.0,
    smooth: Annotated[int, typer.Option(help="Savitzky-Golay window for raw recordings (0: none).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of the IK start-configuration search.")] = 0,
    rate: Annotated[float, typer.Option(help="Samples per second in the exported trajectory (the plan is slowed "
                                        "until the controller's interpolation between them keeps the limits)."
                                        )] = 100.0,
    joint_prefix: Annotated[str, typer.Option(help="Prefix of the exported joint names (e.g. 'left_').")] = "",
    out: Annotated[Path, typer.Option(help="Plan JSON (with a ROS 2 JointTrajectory).")] = Path("plan.json"),
    csv: Annotated[Path | None, typer.Option(help="Also write the trajectory as CSV.")] = None,
    goal: Annotated[Path | None, typer.Option(help="Also write a FollowJointTrajectory goal (.yaml or .json).")]
    = None,
    bag: Annotated[Path | None, typer.Option(help="Also write a rosbag2 folder with the trajectory.")] = None,
    bag_storage: Annotated[str, typer.Option(help="mcap or sqlite3.")] = "mcap",
) -> None:
    """Decode a latent (or take a recording), place it, solve IK and retime it; write plan.json."""
    with user_errors():
        from demospace.robot.ik import IKOptions
        from demospace.robot.model import RobotModel
        from demospace.robot.placement import DEFAULT_CENTER, Placement
        from demospace.robot.plan import model_poses, plan_path

        if limits not in ("driver", "dissertation"):
            raise RobotError(f"--limits {limits!r}: use driver or dissertation.")
        if not (math.isfinite(clearance) and clearance >= 0):
            raise RobotError(f"--clearance {clearance}: give a distance in mm >= 0.")
        cen = parse_floats(center, "--center", 3) if center else list(DEFAULT_CENTER)
        ik_options = IKOptions(seed=seed, collision=collision, clearance=clearance / 1000.0)
        if source.is_file() and not _is_export_file(source):
            from demospace.data import load

            data = load(str(source))
            if not 0 <= index < data.n:
                raise RobotError(f"--index {index} is out of range: {source} has {data.n} demonstrations.")
            poses = data.values[index].astype(float)
            placement = Placement.centered(data.values, cen, math.radians(yaw))
            record: dict[str, Any] = {"data": str(source.absolute()), "index": index}
        else:
            from demospace.library.source import check_latent

            src, tm, zz, record = _model_source(source, z, library)
            outside = check_latent(src, zz, trained=tm, allow_outside_box=allow_outside_box)
            if allow_outside_box:
                record["outside_box"] = outside
                if outside:
                    typer.secho(f"warning: planning outside the {'validated' if src.validated else 'default'} box "
                                f"({'; '.join(outside)}), as asked by --allow-outside-box; the plan records it.",
                                fg=typer.colors.YELLOW, err=True)
            poses = model_poses(tm, zz)
            # every latent of a model is placed by one transform: the one centring its box's centre path
            placement = Placement.centered(model_poses(tm, src.box.centre), cen, math.radians(yaw))
        # `retime` refuses a boundary other than free / rest with a RobotError
        plan = plan_path(poses, robot=RobotModel.gen3(limits=cast("LimitSet", limits)), placement=placement,
                         c_warp=c_warp, grid=grid, boundary=cast("Boundary", boundary), smooth=smooth,
                         ik_options=ik_options, source=record, speed_scale=speed_scale, accel_scale=accel_scale,
                         rate=rate)
        plan.save(out, rate, joint_prefix=joint_prefix)
        written = [str(out)]
        if csv is not None:
            from demospace.robot.export import write_csv

            written.append(str(write_csv(plan, csv, rate)))
        if goal is not None:
            from demospace.robot.ros import write_goal

            written.append(str(write_goal(plan, goal, rate, joint_prefix)))
        if bag is not None:
            from demospace.robot.ros import write_bag

            written.append(str(write_bag(plan, bag, rate, joint_prefix, storage=cast("Any", bag_storage),
                                         overwrite=True)))
        summ = plan.summary()
        margins = summ["margins"]
        typer.echo(f"plan: {', '.join(written)}  duration {plan.duration:.3f} s (c_warp {c_warp:g}, warp cost "
                   f"{summ['warp_cost']:.4f}, boundary {plan.timing.boundary}, {summ['solver']}, "
                   f"{summ['solve_seconds']:.2f} s)")
        typer.echo("margins (1 - peak/limit, fine grid): " + ", ".join(
            f"{k.removesuffix('_margin')} {v:.3f}" for k, v in margins.items()) +
            f"; scales speed {speed_scale:g}, accel {accel_scale:g} ({limits} limits)")
        slow = float(summ.get("controller_slowdown", 1.0))
        typer.echo(f"between the points: the controller's interpolation at {rate:g} Hz keeps the limits"
                   + (f" (the timing slowed {100 * (slow - 1):.1f} % for it)" if slow > 1 else "")
                   + "; export this plan at this rate (--rate)")
        col = summ.get("collision") or {}
        typer.echo(f"collision: min clearance {col.get('min_clearance_mm', float('nan')):.1f} mm "
                   f"({col.get('closest_pair') or 'no pair within the horizon'}); min manipulability "
                   f"{summ['ik']['min_manipulability']:.4f}; path deviation "
                   f"{summ['path_deviation']['max_mm']:.2f} mm max")
        if summ.get("starts_moving") or summ.get("ends_moving"):
            typer.secho("warning: --boundary free: the motion does not start and end at rest (fastest joint "
                        f"{summ['start_joint_speed']:.3f} rad/s at the start, {summ['end_joint_speed']:.3f} rad/s "
                        "at the end); a robot must already move this way when the plan begins.",
                        fg=typer.colors.YELLOW, err=True)


def _is_export_file(path: Path) -> bool:
    from demospace.explore.exports import is_export

    return is_export(path)


@robot_app.command("simulate")
def simulate_cmd(
    plan_file: Annotated[Path, typer.Argument(help="plan.json written by `demospace robot plan`.")],
    feedforward: Annotated[str, typer.Option(help="inverse_dynamics, gravity or none.")] = "inverse_dynamics",
    gains: Annotated[str, typer.Option(help="inertia (M(q)-shaped) or diagonal (per-joint).")] = "inertia",
    bandwidth: Annotated[float, typer.Option(help="Closed-loop natural frequency (Hz).")] = 8.0,
    rate: Annotated[float, typer.Option(help="Control rate (Hz).")] = 500.0,
    timing: Annotated[bool, typer.Option("--timing", help="Simulate the plan's continuous timing instead of the "
                                                          "exported trajectory points.")] = False,
    video: Annotated[Path | None, typer.Option(help="Write an animated GIF of the run.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON on stdout instead of the "
                                                         "line.")] = False,
    out: Annotated[Path | None, typer.Option(help="Also write the summary to this .json file.")] = None,
    legacy_json: Annotated[Path | None, typer.Argument(hidden=True, metavar="", show_default=False)] = None,
) -> None:
    """Simulate a plan in MuJoCo with a PID joint controller (by default the exported points
    themselves, checked first); print tracking errors (mm)."""
    if video is not None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on headless machines
    with user_errors():
        from demospace.cli import emit_result, working
        from demospace.robot.plan import Plan
        from demospace.robot.simulate import render_frames, save_gif, simulate, simulate_points

        plan = Plan.load(plan_file)
        run = simulate if timing else simulate_points
        with working(f"simulating {plan.duration:.2f} s of motion at {rate:g} Hz"):
            sim = run(plan, rate=rate, feedforward=cast("Any", feedforward), bandwidth_hz=bandwidth, gains=gains)
        summ = sim.summary()
        what = "the plan's timing" if timing else "the exported trajectory points"

        def human() -> None:
            typer.echo(f"simulated {what}: {summ['duration_s']:.3f} s at {rate:g} Hz ({feedforward} feedforward, "
                       f"{gains} gains): tracking error max {summ['tracking_error_max_mm']:.2f} mm, rms "
                       f"{summ['tracking_error_rms_mm']:.2f} mm; to the target path max "
                       f"{summ['target_error_max_mm']:.2f} mm; torque saturated in "
                       f"{100 * summ['saturated_fraction']:.1f} % of ticks")

        emit_result(summ, as_json=as_json, out=out, legacy=legacy_json, human=human)
        if video is not None:
            with working("rendering the video"):
                save_gif(render_frames(plan, sim), video)
            typer.echo(f"video: {video}", err=as_json)


def register(app: typer.Typer) -> None:
    """Add the `robot` command group to the demospace CLI."""
    app.add_typer(robot_app, name="robot")
