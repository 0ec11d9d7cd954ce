# A local process pool; torch uses one thread per worker. workers null: one per core.
_target_: eant_torch.executors.ProcessExecutor
workers: null
max_restarts: 3
