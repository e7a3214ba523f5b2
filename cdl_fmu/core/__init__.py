"""Pure NumPy numerical core of the CDL closed loop: no FMI, no files.

Modules use the paper's symbols; each function names the paper's equation label. The equations run
on arrays (the whole fleet, in the monolithic engine) and, compiled by Numba through :mod:`.jit`, on
one vehicle's floats in the slaves' kernels (:mod:`.kernels`).
"""
