seed: 1
generations: 4
population: 6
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
  input_fraction: 1.0
  hidden_activation: tanh
task:
  _target_: eant_torch.tasks.servo.ServoTask
  dof: 3
  split: train
  seed: 0
exploitation:
  _target_: eant_torch.exploitation.es.EvolutionStrategy
  population_factor: 7
  boost_population_factor: 14
  generations: 15
  boost_generations: 30
  runs: 3
  boost_runs: 6
  selection_ratio: 7
  mutation_probability: 0.05
  initial_step_size: 0.2
  min_step_size: 1.0e-05
  improvement_threshold: 0.05
  keep: 1
  max_generations: 300
executor:
  _target_: eant_torch.executors.SerialExecutor
resume: null
progress: false
torch_threads: 1
export: false
experiment: eant_original
