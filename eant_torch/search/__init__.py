"""The search layer: EANT's exploration (population, offspring, exploitation jobs, selection),
successive halving of a generation's runs, and pruning of a finished network.

It drives an exploiter (:mod:`eant_torch.exploitation`) on a task (:mod:`eant_torch.tasks`);
the executor and the reporters are handed in, never imported from above.
"""
