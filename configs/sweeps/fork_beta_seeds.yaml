# beta-VAE on the fork demonstrations: four betas x five seeds (the Table 3.1 / Fig. 3.11 setting).
#   demospace sweep configs/sweeps/fork_beta_seeds.yaml          # from the repository root
#   demospace sweep-report runs/sweeps/fork_beta_seeds --by model.beta
# Re-running the same command continues a killed sweep: finished trials are skipped and
# unfinished ones resume from their last checkpoint. Paths are relative to the current directory.
base: configs/fork_betavae.yaml       # data, model and train of one run; its `out` is ignored
grid:
  model.beta: [0.001, 0.01, 0.1, 1.0]
seeds: 5                              # seeds 0..4, written to train.seed
out: runs/sweeps/fork_beta_seeds
backend: local
workers: 2                            # trials at once (one torch thread each)
