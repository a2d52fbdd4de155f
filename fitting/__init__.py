"""fitting: recover a diffgz scene's material and lights from target images.

    problem = build_problem(scene, "target.ppm", "ka,kd,ks,spec", "kd=0.3,ks=0.8,spec=5")
    result = solve(problem, "lm")          # result.params, result.stderr, result.table()

``fields`` is the table of fittable fields (scene path, range, unit), ``bijectors`` their
transforms, ``params`` how they map to solver variables and how a gauge is fixed;
``targets`` how images map to colours (the HW4 display's bins); ``solvers`` the solvers;
``uncertainty`` the identifiability report and standard errors; ``report`` the error
against run time. Nothing in diffgz imports this package. The public names are loaded on
first use (``python -m fitting --help`` imports no JAX).
"""

from diffgz.lazy import lazy_names

from .errors import FitError

_WHERE = {
    "Problem": "problem", "build_problem": "problem", "synthetic_target": "problem",
    "FitResult": "solvers", "relative_error": "solvers", "solve": "solvers",
    "Target": "targets", "read_target": "targets",
}  # fmt: skip

__all__ = ["FitError", *_WHERE]

__getattr__, __dir__ = lazy_names(__name__, _WHERE)
