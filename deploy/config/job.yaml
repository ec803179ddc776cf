# An example job spec for `placeit submit` (mounted at /config/job.yaml).
scenario: mug-on-table
method: cma_mae
budget: 20000
seed: 0
dr: {trials: 10}
qdgp: false
