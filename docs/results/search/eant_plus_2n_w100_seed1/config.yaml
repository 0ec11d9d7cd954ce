seed: 1
generations: 100
max_fevals: 3000000
halving:
  rung: 200
  eta: 2
population: 6
structural_mutation_probability: 1.0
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
  input_fraction: 1.0
  hidden_activation: tanh
  feed_all_outputs: true
  new_neurons: 2
  self_recurrent: false
task:
  _target_: eant_torch.tasks.servo.ServoTask
  dof: 3
  split: train
  seed: 0
  compiled: true
  dtype: float64
  objective: one_step
  steps: 10
  one_step_weight: 0.0
  feature_noise: 0.0
  focal_error: 0.0
  gain_error: 0.0
  move_noise: 0.0
exploitation:
  _target_: eant_torch.exploitation.cmaes.CMAES
  sigma0: 0.5
  popsize: null
  window: 100
  count_start: false
  tol_improvement: 1.0e-05
  tol_std: 0.0005
  max_generations: 10000
  runs: 1
  keep: 1
  outputs: false
  backend: eigen
  subsample: null
executor:
  _target_: eant_torch.executors.SerialExecutor
neat: null
resume: null
overwrite: false
progress: false
torch_threads: 1
export: false
experiment: eant_plus
