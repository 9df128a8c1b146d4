# Random search on the LASA handwriting shapes on a Ray cluster: 8 draws of (lr, beta, latent
# size) x 3 seeds = 24 trials. Needs `pip install demospace[ray]` (and demospace[formats] for LASA).
#   demospace sweep configs/sweeps/lasa_random_ray.yaml                        # a local Ray, started for the run
#   demospace sweep configs/sweeps/lasa_random_ray.yaml --address auto         # a running cluster (`ray start --head`)
#   demospace sweep configs/sweeps/lasa_random_ray.yaml --backend local        # the same sweep without Ray
# On a cluster of several machines, `out` must be on storage every node sees, and demospace
# must be installed on every node.
base: configs/demo_lasa_betavae.yaml
set:
  train.steps: 3000
  train.max_minutes: null             # a time budget would stop trials early ("stopped", resumable)
random:
  samples: 8
  seed: 0                             # the same seed draws the same values, so re-runs resume
  params:
    train.lr: {loguniform: [1.0e-4, 3.0e-3]}
    model.beta: {loguniform: [1.0e-3, 1.0]}
    model.latent_dim: {randint: [2, 6]}     # both ends included
seeds: [0, 1, 2]
backend: ray
resources: {cpus: 1, gpus: 0}         # what each trial reserves on the cluster
out: runs/sweeps/lasa_random_ray
