"""`demospace robot ...`: plan and simulate from the command line (thin: parse, call, print).

Registered by `demospace.cli` through `register(app)`.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, cast

import typer

from demospace.cli_support import parse_floats, parse_latent, user_errors

if TYPE_CHECKING:
    from demospace.robot.retime import Boundary

robot_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="Run decoded motions on a (simulated) Kinova Gen3: IK, retiming, simulation, export.")


@robot_app.command("plan")
def plan_cmd(
    source: Annotated[Path, typer.Argument(help="Model folder (decode --z), or a pose dataset file (use --index).")],
    z: Annotated[str | None, typer.Option(help="Latent values, comma-separated (model folders).")] = None,
    index: Annotated[int, typer.Option(help="Demonstration to plan when SOURCE is a dataset.")] = 0,
    c_warp: Annotated[float, typer.Option("--c-warp", help="Time-warping budget (0: uniform, inf: none).")] = 0.05,
    grid: Annotated[int, typer.Option(help="Retiming grid points.")] = 100,
    boundary: Annotated[str, typer.Option(help="free (end speeds free) or rest (start and stop at rest).")] = "free",
    center: Annotated[str | None, typer.Option(help="Place the path's centre here, base frame x,y,z (m).")] = None,
    yaw: Annotated[float, typer.Option(help="Heading of the demonstration frame about the vertical (deg).")] = -90.0,
    smooth: Annotated[int, typer.Option(help="Savitzky-Golay window for raw recordings (0: none).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of the IK start-configuration search.")] = 0,
    rate: Annotated[float, typer.Option(help="Samples per second in the exported trajectory.")] = 100.0,
    out: Annotated[Path, typer.Option(help="Plan JSON (with a ROS-style JointTrajectory).")] = Path("plan.json"),
    csv: Annotated[Path | None, typer.Option(help="Also write the trajectory as CSV.")] = None,
) -> None:
    """Decode a latent (or take a recording), place it, solve IK and retime it; write plan.json."""
    with user_errors():
        from demospace.robot.ik import IKOptions
        from demospace.robot.placement import DEFAULT_CENTER, Placement
        from demospace.robot.plan import model_poses, plan_path

        cen = parse_floats(center, "--center", 3) if center else list(DEFAULT_CENTER)
        ik_options = IKOptions(seed=seed)
        if source.is_dir():
            from demospace.trained import load_model

            tm = load_model(source)
            dim = tm.latent_dim
            zz = parse_latent(z, dim) if z else [0.0] * dim
            poses = model_poses(tm, zz)
            placement = Placement.centered(model_poses(tm, [0.0] * dim), cen, math.radians(yaw))
            src: dict[str, Any] = {"model": str(source), "family": tm.family, "z": zz}
        else:
            from demospace.data import load
            from demospace.robot.errors import RobotError

            data = load(str(source))
            if not 0 <= index < data.n:
                raise RobotError(f"--index {index} is out of range: {source} has {data.n} demonstrations.")
            poses = data.values[index].astype(float)
            placement = Placement.centered(data.values, cen, math.radians(yaw))
            src = {"data": str(source), "index": index}
        # `retime` refuses a boundary other than free / rest with a RobotError
        plan = plan_path(poses, placement=placement, c_warp=c_warp, grid=grid, boundary=cast("Boundary", boundary),
                         smooth=smooth, ik_options=ik_options, source=src)
        plan.save(out, rate)
        if csv is not None:
            from demospace.robot.export import write_csv

            write_csv(plan, csv, rate)
        summ = plan.summary()
        typer.echo(f"plan: {out}  duration {plan.duration:.3f} s (c_warp {c_warp:g}, warp cost "
                   f"{summ['warp_cost']:.4f}, {summ['solver']}, {summ['solve_seconds']:.2f} s)")
        typer.echo(f"margins: speed {summ.get('speed_margin', float('nan')):.3f}, torque "
                   f"{summ.get('torque_margin', float('nan')):.3f} (1 - peak/limit on a {summ['check_grid']}-point "
                   f"grid); min manipulability {summ['ik']['min_manipulability']:.4f}; path deviation "
                   f"{summ['path_deviation']['max_mm']:.2f} mm max")


@robot_app.command("simulate")
def simulate_cmd(
    plan_file: Annotated[Path, typer.Argument(help="plan.json written by `demospace robot plan`.")],
    feedforward: Annotated[str, typer.Option(help="inverse_dynamics, gravity or none.")] = "inverse_dynamics",
    gains: Annotated[str, typer.Option(help="inertia (M(q)-shaped) or diagonal (per-joint).")] = "inertia",
    bandwidth: Annotated[float, typer.Option(help="Closed-loop natural frequency (Hz).")] = 8.0,
    rate: Annotated[float, typer.Option(help="Control rate (Hz).")] = 500.0,
    video: Annotated[Path | None, typer.Option(help="Write an animated GIF of the run.")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Write the summary as JSON.")] = None,
) -> None:
    """Simulate a plan in MuJoCo with a PID joint controller; print tracking errors (mm)."""
    if video is not None:
        os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on headless machines
    with user_errors():
        from demospace.robot.plan import Plan
        from demospace.robot.simulate import render_frames, save_gif, simulate

        plan = Plan.load(plan_file)
        sim = simulate(plan, rate=rate, feedforward=feedforward, bandwidth_hz=bandwidth, gains=gains)  # type: ignore[arg-type]
        summ = sim.summary()
        typer.echo(f"simulated {summ['duration_s']:.3f} s at {rate:g} Hz ({feedforward} feedforward, {gains} gains): "
                   f"tracking error max {summ['tracking_error_max_mm']:.2f} mm, rms "
                   f"{summ['tracking_error_rms_mm']:.2f} mm; to the target path max "
                   f"{summ['target_error_max_mm']:.2f} mm; torque saturated in "
                   f"{100 * summ['saturated_fraction']:.1f} % of ticks")
        if json_out is not None:
            json_out.write_text(json.dumps(summ, indent=2))
        if video is not None:
            save_gif(render_frames(plan, sim), video)
            typer.echo(f"video: {video}")


def register(app: typer.Typer) -> None:
    """Add the `robot` command group to the demospace CLI."""
    app.add_typer(robot_app, name="robot")
