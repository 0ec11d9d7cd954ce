seed: 1
generations: 11
max_fevals: null
population: 20
structural_mutation_probability: 0.5
crossover_probability: 0.0
output_activation: linear
selection: paper
clone_tolerance: 1.0e-06
initial_structure:
  _target_: eant_torch.genome.initial.Minimal
pruning: null
mutation:
  _target_: eant_torch.genome.mutation.StructuralMutation
  p_add_subnetwork: 1.0
  p_add_forward: 1.0
  p_remove_forward: 0.5
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
  p_add_input: 0.0
  p_remove_input: 0.0
  input_fraction: 0.5
  hidden_activation: tanh
task:
  _target_: eant_torch.tasks.servo.ServoTask
  dof: 3
  split: train
  seed: 0
  compiled: true
  objective: one_step
  steps: 10
  feature_noise: 0.0
  focal_error: 0.0
  gain_error: 0.0
  move_noise: 0.0
exploitation:
  _target_: eant_torch.exploitation.cmaes.CMAES
  sigma0: 0.5
  popsize: null
  window: 5000
  tol_improvement: 1.0e-05
  tol_std: 0.0005
  max_generations: 10000
  runs: 3
  keep: 2
  outputs: false
  backend: eigen
  subsample: null
executor:
  _target_: eant_torch.executors.ProcessExecutor
  workers: 2
  max_restarts: 3
resume: null
overwrite: false
progress: false
torch_threads: 1
export: true
experiment: cmaes_few
