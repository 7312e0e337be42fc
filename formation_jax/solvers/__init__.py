"""Solvers that diffrax does not ship: Rosenbrock methods (rosenbrock.py, tableaux.py)."""

from .rosenbrock import Rosenbrock, RosenbrockInterpolation
from .tableaux import RODAS4, RODAS5P, ROS3P, TABLEAUX, Tableau

__all__ = ["Rosenbrock", "RosenbrockInterpolation", "Tableau", "TABLEAUX", "RODAS5P", "RODAS4", "ROS3P"]
