"""The solver of the horizon NLP: IPOPT with its options, the compiled oracles, and one solver per
iteration cap over the same NLP.

IPOPT is warm-started from the previous solution shifted by the executed stages (the new tail repeats
the last control) with its multipliers, and capped at `max_iter` (7) iterations: a receding horizon
needs a good step, not an exact optimum, and the planner verifies every executed step itself (measured
on the reference job: 8 iterations gave the same metric as 15 at half the time, 5 were worse; over
three start variants 7 gave 6.3-6.8e-6 against 6.6-7.4e-6 with 8, 13 % faster; 6 gave 1.2e-5). Solvers
over the same functions with `retry_iter` iterations (when the first one's step is rejected by the
planner's safety check) and `repair_iter` (a separation repair's re-solve) are built on first use.
Multipliers of the parameters are not computed (`calc_lam_p` off: an extra derivative per solve that
nobody reads).

With `jit` the NLP's functions and derivative oracles (cost, constraints, gradient, constraint
Jacobian, structured Hessian) are compiled to C once and cached on disk by a hash of what the code
depends on; the other problem data are parameters. Measured (callgrind, 30 reference solves): the
compiled cost and constraints and the reordered dense products cut a solve's instructions by 18 %
with bit-identical solutions. A solve is now about half MUMPS (85 % of iterations need an inertia
correction, a second factorization; a convex Hessian without the constraints' curvature avoided most
of them but doubled the reference job's metric) and a fifth the Hessian.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np


class NlpSolution(NamedTuple):
    """One solve's answer: the decision vector, its multipliers, IPOPT's status and iterations."""

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    status: str
    iterations: int


def ipopt_options(settings) -> dict:
    """The IPOPT options every solver shares (`settings`: the NLP's NlpSettings)."""
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": settings.max_iter, "ipopt.tol": settings.tol,
            "ipopt.acceptable_tol": settings.acceptable_tol, "ipopt.acceptable_iter": 2,
            "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6, "ipopt.warm_start_slack_bound_push": 1e-6,
            "ipopt.mu_init": 1e-3, "calc_lam_p": False}
    opts.update(dict(settings.ipopt_options))
    return opts


class IpoptSolver:
    """IPOPT over one NLP {x: w, p: params, f, g}, built once per iteration cap; with `code_key` (a
    hash of everything the generated code depends on) its functions and oracles are compiled first."""

    def __init__(self, nlp: dict, opts: dict, max_iter: int, code_key: str | None = None):
        self.nlp, self.opts = nlp, opts
        if code_key is not None:
            self.nlp, self.opts = self._compiled(nlp, opts, code_key)
        self._solvers: dict[int, ca.Function] = {}
        self.default = self.with_cap(max_iter)

    @staticmethod
    def _compiled(nlp: dict, opts: dict, code_key: str) -> tuple[dict, dict]:
        """The NLP and options over compiled functions and oracles (unchanged without a C compiler)."""
        # Compile the NLP's functions and derivative oracles into one shared library, cached by
        # content; solvers then run over compiled f and g (interpreted, their line-search evaluations
        # cost a tenth of a solve) with the compiled oracles handed in, so CasADi never differentiates them.
        names = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
        solver = ca.nlpsol("horizon", "ipopt", nlp, opts)

        def functions():
            own = [solver.get_function(name) for name in names]
            return own + [fn.jacobian() for fn in own[:2]]   # jac_nlp_f, jac_nlp_g: what CasADi asks of f, g
        library = compile_library(functions, "ergoplan_horizon", code_key)
        if library is None:
            return nlp, opts
        ext = {name: ca.external(name, library) for name in names}
        w, params = nlp["x"], nlp["p"]
        compiled = {"x": w, "p": params, "f": ext["nlp_f"](w, params), "g": ext["nlp_g"](w, params)}
        return compiled, dict(opts, grad_f=ext["nlp_grad_f"], jac_g=ext["nlp_jac_g"], hess_lag=ext["nlp_hess_l"])

    def with_cap(self, max_iter: int) -> ca.Function:
        """The IPOPT solver capped at max_iter iterations (built once per cap, all over the same NLP
        and compiled oracles)."""
        if max_iter not in self._solvers:
            self._solvers[max_iter] = ca.nlpsol(f"horizon_{max_iter}", "ipopt", self.nlp,
                                                dict(self.opts, **{"ipopt.max_iter": max_iter}))
        return self._solvers[max_iter]

    def solve(self, solver: ca.Function, **arguments) -> NlpSolution:
        sol = solver(**arguments)
        stats = solver.stats()
        return NlpSolution(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(),
                           np.asarray(sol["lam_g"]).ravel(), stats["return_status"], stats["iter_count"])


def source_bytes(*modules) -> bytes:
    """The source files of modules, for a code key: what the generated code's expressions come from."""
    return b"".join(Path(module.__file__).read_bytes() for module in modules)


# CasADi's dense product accumulates each z[j, i] over k in the innermost loop, striding through x. The
# same sums in the same order, eight rows at a time in registers (contiguous loads that vectorize),
# are bit-identical and several times faster for the structured Hessian's Gram products.
_DENSE_PRODUCT = """    for (i=0; i<ncol_y; ++i) {
      for (j=0; j<nrow_x; ++j) {
        for (k=0; k<ncol_x; ++k) {
          z[j + i*nrow_x] += x[j + k*nrow_x] * y[k + i*ncol_x];
        }
      }
    }"""
_DENSE_PRODUCT_CONTIGUOUS = """    for (i=0; i<ncol_y; ++i) {
      casadi_real* zi = z + i*nrow_x;
      const casadi_real* yi = y + i*ncol_x;
      for (j=0; j+8<=nrow_x; j+=8) {
        casadi_real acc[8];
        casadi_int r;
        for (r=0; r<8; ++r) acc[r] = zi[j + r];
        for (k=0; k<ncol_x; ++k) {
          const casadi_real* xk = x + j + k*nrow_x;
          for (r=0; r<8; ++r) acc[r] += xk[r] * yi[k];
        }
        for (r=0; r<8; ++r) zi[j + r] = acc[r];
      }
      for (; j<nrow_x; ++j) {
        casadi_real zj = zi[j];
        for (k=0; k<ncol_x; ++k) zj += x[j + k*nrow_x] * yi[k];
        zi[j] = zj;
      }
    }"""


def compile_library(functions, name: str, key: str) -> str | None:
    """C code for `functions()` in one file, compiled with -O3 into a shared library kept in a cache
    folder (ERGOPLAN_CACHE, else ~/.cache/ergoplan) under `key`, a hash of everything the code
    depends on; None without a C compiler. Generation is skipped on a cache hit. The dense matrix
    product's loops are reordered for contiguous access (same sums, same order: same bits)."""
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        return None
    cache = Path(os.environ.get("ERGOPLAN_CACHE", Path.home() / ".cache" / "ergoplan"))
    library = cache / f"{name}_{key}.so"
    if library.exists():
        return str(library)
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions():
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c")
        source.write_text(source.read_text().replace(_DENSE_PRODUCT, _DENSE_PRODUCT_CONTIGUOUS))
        built = Path(tmp, library.name)
        subprocess.run([compiler, "-O3", "-shared", "-fPIC", "-o", str(built), str(source), "-lm"],
                       check=True, capture_output=True)
        os.replace(built, library)     # atomic: concurrent builders never see half a file
    return str(library)
