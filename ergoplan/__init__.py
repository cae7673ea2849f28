"""ergoplan: job planner and toolpath compiler for multi-robot ergodic surface micro-patterning."""

import os
import sys

# One BLAS/OpenMP thread per process: ergoplan's parallel work goes to its own worker pool, and a
# multi-threaded BLAS both competes with those workers for the cores and changes the order of
# floating-point sums with the thread count, so the same job and seed would give different plans on
# machines with different core counts (measured: the club plan's bytes changed). The variables cover
# every BLAS loaded from now on (CasADi's, at its first solver); one that is already loaded (numpy
# imported before ergoplan) is limited through threadpoolctl.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
if "numpy" in sys.modules:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)

__version__ = "0.1.0"
