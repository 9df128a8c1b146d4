# Pose-time CurvVAE (dissertation 2.4.2-2.4.3) on the real fork demonstrations: latent 3,
# beta = gamma = 0.001, 3,000 batches of 256 (pose, time) pairs, each pair from one trajectory.
# batch_size 256 >= the 180 training trajectories: every step draws its 256 pairs from all of them.
# Validation: 60 of the 240 (seed 0), as the other fork configs.
# Curvature as the reference code measures it (512 points from a Gaussian fitted to the batch's
# embeddings, shell radius 0.5 x their spread): on this split it gave val A-RMSE 0.51 against
# 0.53 with gamma = 0 and 0.71 with the model defaults (the noisy embeddings, radius 0.01), one
# seed each; the small fixed radius mostly samples the ReLU decoder's kinks.
data:
  source: ../shared/data/fork_yarn/train.npz
  options: {key: train}
  val_fraction: 0.25
  split_seed: 0
model:
  family: curv_vae
  latent_dim: 3
  beta: 0.001
  gamma: 0.001
  pairs_per_step: 256
  curv_points: gaussian
  curv_n_points: 512
  curv_relative: true
  curv_radius: 0.5
train:
  steps: 3000
  batch_size: 256
  lr: 1.0e-3
  eval_every: 500
  checkpoint_every: 1000
out: runs/fork_curvvae
