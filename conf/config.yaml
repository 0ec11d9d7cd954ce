# The run's configuration. Groups: task/, exploitation/, mutation/, executor/;
# the paper's three variants are in experiment/ (python train.py +experiment=cmaes_few).
defaults:
  - run_schema
  - task: servo3dof
  - exploitation: cmaes_few
  - mutation: default
  - initial_structure: minimal
  - executor: serial
  - override hydra/job_logging: none   # no log file: nothing is written before the run's checks
  - _self_

seed: 0                       # determines the whole run (with the config)
generations: 11               # exploration generations after the initial exploitation
max_fevals: null              # a budget: the run ends once this many fitness evaluations are spent (resumable)
halving: null                 # {rung: R, eta: E}: successive halving of each generation's CMA-ES runs (eant_torch/search/halving.py)
population: 20                # up to this many individuals in the exploration
offspring: null               # offspring per generation, the members in rank order as parents, cycled (null: one per member, the paper's)
structural_mutation_probability: 0.5
crossover_probability: 0.0    # off in the paper's experiments
output_activation: linear     # activation of the output neurons of the initial network
selection: paper              # paper: a structure at most doubles per generation, near-clones kept once; legacy: best first
clone_tolerance: 1.0e-06      # near-clones: same structure, train fitness equal within this (relative)
champion: null                # the run's result: null, the best member on train fitness; validation: on the task's validation split
pruning: null                 # a tolerance (e.g. 0.005): prune the final champion into best_pruned.json
resume: null                  # a run directory to continue from its last complete generation
overwrite: false              # true: clear a previous run's results from the run directory and start afresh
progress: true
torch_threads: 1              # torch threads in this process (1: as in pool workers, same floats; null: torch's default)
export: true                  # also save the best network as a torch.export program
experiment: custom

hydra:
  output_subdir: null         # the run writes its own config.yaml and run.json, after every check
  callbacks:
    run_dir:                  # refuses a bad run directory or resume= path before Hydra creates it
      _target_: eant_torch.run.directory.RunDirCheck
  run:
    dir: ${first_set:${resume},outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
