defaults:
  - ray_schema
  - _self_
# Ray tasks (the `ray` extra). address "": start a local Ray with `workers` CPUs;
# "auto" or "ray://host:port": join an existing cluster (workers then ignored).
address: ""
workers: null
max_retries: 3
