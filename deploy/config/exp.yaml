# An example experiment for `placeit batch` (mounted at /config/exp.yaml).
name: tabletop-sweep
scenarios: [mug-on-table, banana-on-table]
methods: [cma_mae, contact_me_rand]
seeds: [0, 1]
budgets: [20000]
dr: {trials: 10}
