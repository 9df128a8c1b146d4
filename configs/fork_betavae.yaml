# beta-VAE on the real fork demonstrations (Table 3.1 setting: latent 3, Adam lr 1e-4, batch 64).
data:
  source: ../shared/data/fork_yarn/train.npz
  options: {key: train}
  val_fraction: 0.25   # 180 / 60
  split_seed: 0
model:
  family: beta_vae
  latent_dim: 3
  beta: 0.01
train:
  epochs: 2000
  batch_size: 64
  lr: 1.0e-4
  eval_every: 500
  checkpoint_every: 1000
out: runs/fork_betavae
