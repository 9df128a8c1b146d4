# JL1-VAE on three-dots (dissertation 4.5, A.12-A.13): beta = 4, gamma = 0.1, 10 latents,
# Table A.2 architecture, Bernoulli loss, 300,000 independently drawn batches of 64 from a
# seeded cache of 500,000 images, Adam 1e-4, beta and gamma annealed from 0 over 100,000 batches.
# The Jacobian estimator: "fd" is the reference's (all 10 columns by finite differences, ~11x the
# cost of a beta-VAE batch on a CPU); "sampled" with one column per image is an unbiased estimate
# at 2.2x with the penalty at z.detach() (the reference's gradient: it trains the decoder only).
# jacobian_detach: false shares the reconstruction's decoder call (1.7x) but lets the penalty's
# gradient reach the encoder, and on three-dots that collapsed the posterior in every run we made
# (KL 0 nats after 4,000 batches; docs/BENCHMARKS.md, "Fig. 4.6 on three-dots"), so it is not the
# default. A shorter run: --steps 3000 --set train.anneal.beta=1000
# --set train.anneal.jacobian_gamma=1000 --set data.options.n_images=100000.
data:
  source: images:three_dots
  options: {n_images: 500000, seed: 0}
  val_fraction: 0.002
model:
  family: image_vae
  latent_dim: 10
  beta: 4.0
  jacobian_gamma: 0.1
  jacobian: sampled
  jacobian_columns: 1
  jacobian_detach: true
train:
  steps: 300000
  batch_size: 64
  lr: 1.0e-4
  sampling: independent
  anneal: {beta: 100000, jacobian_gamma: 100000}
  checkpoint_every: 2000
  log_every: 50
  eval_every: 5000
out: runs/threedots_jl1vae
