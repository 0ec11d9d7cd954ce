"""Tasks turn network weights into fitness: ``task.evaluate(net, W) -> Tensor[P]``."""
