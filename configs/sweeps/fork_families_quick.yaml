# A one-minute sweep: beta-VAE against PCA on the fork demonstrations, 2 latent sizes x 2 seeds.
# Sweeping a whole section (`model`) replaces the base's section with each mapping, so model
# families with different keys can be compared; `model.latent_dim` is then set in each of them.
#   demospace sweep configs/sweeps/fork_families_quick.yaml && demospace sweep-report runs/sweeps/fork_families_quick
base: configs/fork_betavae.yaml
set:
  train.steps: 300
  train.eval_every: 0
  train.checkpoint_every: 100
grid:
  model:
    - {family: beta_vae, beta: 0.01}
    - {family: pca}
  model.latent_dim: [2, 3]
seeds: 2
out: runs/sweeps/fork_families_quick
workers: 2
