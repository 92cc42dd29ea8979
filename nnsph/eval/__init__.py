"""Evaluation of runs: metrics of one run, of a run against WCSPH, ensembles and quality bars.

`metrics` re-exports the metric functions of `single`, `pair`, `profiles` and `spatial`.
"""

from nnsph.eval import metrics as _metrics
from nnsph.eval.metrics import *  # noqa: F403

__all__ = list(_metrics.__all__)
