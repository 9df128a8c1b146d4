# make demo: TimewarpVAE (chapter 3) on all 30 LASA handwriting shapes.
data:
  source: lasa:all
  val_fraction: 0.2
  split_seed: 0
model:
  family: timewarp_vae
  latent_dim: 4
  beta: 0.01
  g_grid: 512
train:
  steps: 4000
  batch_size: 64
  lr: 1.0e-3
  timing_noise: 0.1
  anneal: {beta: 1000}
  eval_every: 500
  checkpoint_every: 1000
  max_minutes: 3.0
out: runs/demo_lasa_timewarpvae
