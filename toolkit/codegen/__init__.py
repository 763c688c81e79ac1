"""Generated C backend of the projected constrained iLQR (docs/method.md, 'Implementation').

- :mod:`toolkit.codegen.generate` -- the per-stage CasADi kernels of a problem (Gauss-Newton
  blocks, terminal blocks and the terminal residual's curvature, clearances and their Jacobian, stage and terminal cost) in
  ``tk_kernels.c``, the dynamics' in ``tk_dynamics.c``, and ``problem_config.h`` with the dimensions;
- ``toolkit/codegen/csrc/`` -- the hand-written solver core, one file per phase as in
  ``toolkit/planner/`` (``linearize.c``, ``active_set.c``, ``projection.c``, ``lq.c``, ``merit.c``,
  ``l1qp.c``, ``ilqr.c``: the loop; ``workspace.c``; ``core.h``: what they share; ``constants.h``:
  from :mod:`toolkit.planner.constants`; ``linalg.c``: Cholesky, one-sided Jacobi SVD);
- :mod:`toolkit.codegen.structure` -- the structure key of a problem, which keys its compiled library
  without generating code (every number of the statement is runtime data);
- :mod:`toolkit.codegen.objects` -- the library's translation units compiled in parallel, each
  object cached (the dynamics' kernels of a known robot are not compiled again);
- :mod:`toolkit.codegen.build` -- compile and cache the shared library, and :class:`CSolver`, the
  ctypes wrapper with the same ``solve`` as :class:`toolkit.planner.ilqr.ProjectedILQR`;
- :mod:`toolkit.codegen.export` -- :func:`export_package`: a standalone C package of one problem
  (kernels, core, ``planner.h`` API, the problem's data, CMakeLists.txt, an example).

Usage::

    from toolkit.codegen import CSolver
    result = CSolver(problem, ILQROptions()).solve(xs_init, us_init)   # result.backend == "c"
"""

from .build import CSolver, build_library, cache_root
from .export import build_package, export_package
from .generate import KERNELS
from .generate import generate as generate_sources  # the submodule keeps the name ``generate``

__all__ = ["CSolver", "KERNELS", "build_library", "build_package", "cache_root", "export_package", "generate_sources"]
