defaults:
  - process_schema
  - _self_
# A local process pool; torch uses one thread per worker. workers null: one per core.
workers: null
max_restarts: 3
