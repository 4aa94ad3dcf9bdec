"""The reproduction's figures as ``notebooks/reproduction.ipynb`` draws them:
``load_all(root)`` and ``draw(name, data, series)``, from :mod:`experiments.paper`."""

from experiments.paper.figures import draw
from experiments.paper.series import load_all

__all__ = ["draw", "load_all"]
