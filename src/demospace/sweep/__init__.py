"""Sweeps: many trainings (grid / random search over config keys x seeds), locally or on Ray.

    spec = load_sweep("configs/sweeps/beta_grid.yaml")   # validate SWEEP.yaml
    result = run_sweep(spec)                             # resumable; results.csv, one row per trial
    write_sweep_report(result.folder)                    # report.md + PNG plots

Modules: `spec` (SWEEP.yaml), `spaces` (grid, random), `trial` (one trial on disk, the worker
code), `backends` (local pool / Ray), `runner` (resume, failures), `results` (results.csv),
`summary` (sweep-report tables, plots), `progress` (live counts, ETA), `commands` (the CLI).
"""

from demospace.sweep.results import read_results
from demospace.sweep.runner import SweepPlan, SweepResult, plan_sweep, run_sweep
from demospace.sweep.spec import SweepSpec, Trial, load_sweep
from demospace.sweep.summary import aggregate, write_sweep_report

__all__ = ["SweepPlan", "SweepResult", "SweepSpec", "Trial", "aggregate", "load_sweep", "plan_sweep",
           "read_results", "run_sweep", "write_sweep_report"]
