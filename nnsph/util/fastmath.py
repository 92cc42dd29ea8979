"""Numba fastmath flags for kernels whose result a health check reads.

``fastmath=True`` lets LLVM assume no value is NaN or inf (``nnan``, ``ninf``): ``max(m, nan)``
then keeps m and a NaN index skips every node, so a NaN state reads as a finite one. Kernels
that feed a check use `NAN_SAFE`, the other fastmath flags (reassociation, reciprocals,
contraction, approximate functions, no signed zeros), which cost nothing measurable. Even
these, combined, have been seen to fold ``math.isfinite`` of a NaN to True (`nnsph.apic`): a
kernel whose whole job is to find a NaN compiles without fastmath (`nnsph.util.checks`), and a
kernel that tests one compares ``x != x`` or is covered by a test with a NaN input.
"""

NAN_SAFE = {"nsz", "arcp", "contract", "afn", "reassoc"}  # a set: Numba takes no frozenset
