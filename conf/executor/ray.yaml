# Ray tasks (the `ray` extra). address "": start a local Ray with `workers` CPUs;
# "auto" or "ray://host:port": join an existing cluster (workers then ignored).
_target_: eant_torch.executors.RayExecutor
address: ""
workers: null
max_retries: 3
