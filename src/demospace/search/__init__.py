"""Latent search (dissertation 2.5.3): pick latents whose decoded trajectories meet a goal,
e.g. a start pose tilted 45 degrees off vertical.

    from demospace.search import missed_targets, objectives, search_latent, target_report
    trained = ds.load_model("runs/fork_curvvae")
    goal = objectives.start_tilt(45.0, trained.channels)
    result = search_latent(trained, goal, restarts=16, seed=0)
    result.z, result.value, result.trajectory   # latent, degrees^2, (T, D) physical units
    # did it get there? (a box too small for the target is a miss, not an error)
    tilt = float(objectives.tilt_degrees(torch.as_tensor(result.trajectory[0, 3:7])))
    missed_targets(target_report({"start_tilt_deg": 45.0}, {"start_tilt_deg": tilt}))
"""

from demospace.search import objectives
from demospace.search.latent import (
    TARGET_TOLERANCE,
    SearchError,
    SearchResult,
    missed_targets,
    search_latent,
    target_report,
)

__all__ = ["TARGET_TOLERANCE", "SearchError", "SearchResult", "missed_targets", "objectives", "search_latent",
           "target_report"]
