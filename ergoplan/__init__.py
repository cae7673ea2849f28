"""ergoplan: job planner and toolpath compiler for multi-robot ergodic surface micro-patterning."""

__version__ = "0.1.0"
