"""Tools around the command: benchmarks, profiles, the README's copies, migrations.

Each is ``python -m experiments.tools.NAME``. They import the command and the figure
layer, never a study.
"""
