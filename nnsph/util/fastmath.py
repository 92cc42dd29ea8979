"""Numba fastmath flags for kernels whose result a health check reads.

``fastmath=True`` lets LLVM assume no value is NaN or inf (``nnan``, ``ninf``): ``max(m, nan)``
then keeps m and a NaN index skips every node, so a NaN state reads as a finite one. Kernels
that feed a check use `NAN_SAFE`, the other fastmath flags (reassociation, reciprocals,
contraction, approximate functions, no signed zeros), which cost nothing measurable.
"""

NAN_SAFE = {"nsz", "arcp", "contract", "afn", "reassoc"}  # a set: Numba takes no frozenset
