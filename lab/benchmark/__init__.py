"""The benchmark: fixed splits of synthetic scenes (splits.py), one registry of methods
(methods.py), and ``python -m lab benchmark`` (cli.py) that runs, scores and tabulates them."""
