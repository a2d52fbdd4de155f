"""fitting: recover a diffgz scene's material and lights from target images.

    problem = build_problem(scene, "target.ppm", "ka,kd,ks,spec", "kd=0.3,ks=0.8,spec=5")
    result = solve(problem, "lm")          # result.params, result.stderr, result.table()

``params`` says how constrained fields map to solver variables and how a gauge is fixed;
``targets`` how images map to colours (the HW4 display's bins); ``solve`` the solvers;
``uncertainty`` the identifiability report and standard errors; ``report`` the error
against run time. Nothing in diffgz imports this package.
"""

from .errors import FitError
from .problem import Problem, build_problem, synthetic_target
from .solve import FitResult, relative_error, solve
from .targets import Target, read_target

__all__ = ["FitError", "FitResult", "Problem", "Target", "build_problem", "read_target", "relative_error",
           "solve", "synthetic_target"]  # fmt: skip
