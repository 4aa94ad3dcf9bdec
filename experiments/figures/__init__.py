"""The figure layer every study shares: cells, their parts, verdicts.

``python -m experiments.STUDY FIGURE`` runs a study's cells, one ``experiments.run``
command each. It imports the command (:mod:`experiments.command`), never a tool, and
no study by name: it finds the study packages at run time (:func:`suite.studies`).
"""
