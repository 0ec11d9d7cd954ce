"""eant-torch: EANT neuroevolution with CMA-ES exploitation, in PyTorch."""

__version__ = "0.1.0"
