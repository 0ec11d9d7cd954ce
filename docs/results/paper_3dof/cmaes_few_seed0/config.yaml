seed: 0
generations: 8
population: 10
structural_mutation_probability: 0.5
crossover_probability: 0.0
output_activation: linear
mutation:
  _target_: eant_torch.genome.mutation.StructuralMutation
  p_add_subnetwork: 1.0
  p_add_forward: 1.0
  p_remove_forward: 0.5
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
  input_fraction: 0.5
  hidden_activation: tanh
task:
  _target_: eant_torch.tasks.servo.ServoTask
  dof: 3
  split: train
  seed: 0
exploitation:
  _target_: eant_torch.exploitation.cmaes.CMAES
  sigma0: 0.5
  popsize: null
  window: 5000
  tol_improvement: 1.0e-05
  tol_std: 0.0005
  max_generations: 1000
  runs: 3
  keep: 2
  outputs: false
executor:
  _target_: eant_torch.executors.ProcessExecutor
  workers: 2
  max_restarts: 3
resume: null
progress: true
torch_threads: 1
export: true
experiment: cmaes_few
