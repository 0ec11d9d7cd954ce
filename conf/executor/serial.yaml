# In-process, one job after another (the default).
_target_: eant_torch.executors.SerialExecutor
