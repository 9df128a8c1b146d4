# TimewarpVAE on the real fork demonstrations (Table 3.1: latent 3, Adam lr 1e-4, batch 64,
# timing noise eta 0.1, lambda 0.05). Validation: 60 of the 240 (seed 0).
data:
  source: ../shared/data/fork_yarn/train.npz
  options: {key: train}
  val_fraction: 0.25
  split_seed: 0
model:
  family: timewarp_vae
  latent_dim: 3
  beta: 0.01
  lambda_warp: 0.05
  g_grid: 512          # exact g at 512 knots, interpolated: ~6x faster steps (docs/BENCHMARKS.md)
train:
  epochs: 5000
  batch_size: 64
  lr: 1.0e-4
  timing_noise: 0.1
  eval_every: 300
  checkpoint_every: 1500
out: runs/fork_timewarpvae
