# make demo: beta-VAE (Table A.1 architecture) on all 30 LASA handwriting shapes.
data:
  source: lasa:all
  n_steps: 200
  val_fraction: 0.2
  split_seed: 0
model:
  family: beta_vae
  latent_dim: 4
  beta: 0.01
train:
  steps: 8000
  batch_size: 64
  lr: 1.0e-3
  anneal: {beta: 1000}
  eval_every: 500
  checkpoint_every: 1000
  max_minutes: 2.0
out: runs/demo_lasa_betavae
