# JL1-VAE on 16 x 16 natural-image patches (dissertation 4.5.1, A.14; Fig. 4.1): beta = 0.01,
# gamma = 0.01, 10 latents, Table A.3 architecture, 100,000 batches of 128 from 100,000 crops,
# reshuffled every epoch, Adam 1e-3, beta and gamma annealed from 0 over the first 50,000 batches.
# The crops come from the photographs bundled with scikit-image (pip install demospace[images]),
# whitened as Olshausen & Field's scenes were. beta-VAE: --set model.jacobian_gamma=0.
# Then: demospace image-bases --model JL1-VAE=runs/patches_jl1vae --out bases.png
# Not yet run to its full 100,000 batches here: a 6,000-batch run (anneal 3,000) ended with a
# collapsed posterior (KL 0 nats; beta-VAE 1.9 nats), with the penalty's gradient shared and also at
# z.detach() (4,000 batches). The min-max-scaled whitened crops have a pixel SD of only 0.025, which
# leaves the Bernoulli loss little to gain from the latents; the Fig. 4.1 model panel is still to be made.
data:
  source: images:patches
  options: {n_patches: 100000, seed: 0}
  val_fraction: 0.01
model:
  family: image_vae
  image_size: 16
  latent_dim: 10
  beta: 0.01
  jacobian_gamma: 0.01
  jacobian: sampled
  jacobian_columns: 1
  jacobian_detach: true
train:
  steps: 100000
  batch_size: 128
  lr: 1.0e-3
  sampling: epoch
  anneal: {beta: 50000, jacobian_gamma: 50000}
  checkpoint_every: 2000
  log_every: 50
  eval_every: 5000
out: runs/patches_jl1vae
