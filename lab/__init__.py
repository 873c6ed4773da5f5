"""Development code, left out of the extension zip: the synthetic scene generator, the benchmark
and evaluation on its exact ground truth, and the speed comparison. ``python -m lab COMMAND``."""
