"""ergoplan: job planner and toolpath compiler for multi-robot ergodic surface micro-patterning."""

import os

# One BLAS/OpenMP thread per process, set before numpy or CasADi load their BLAS: ergoplan's parallel
# work goes to its own worker pool, and a multi-threaded BLAS both competes with those workers for the
# cores and changes the order of floating-point sums with the core count, so the same job and seed
# would give different plans on different machines (measured: the club plan's bytes changed).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

__version__ = "0.1.0"
