"""The command, ``python -m experiments.run``: words -> plan -> folder -> runs.

The lowest layer of ``experiments/``: it imports neither the figure layer, the tools
nor a study. Its entry point is ``experiments/run.py``.
"""
