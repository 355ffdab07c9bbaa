"""Pure control computations: no I/O, no clocks, no threads; deterministic for given inputs.

stkf (eqs. 4-13), gains (FREN, eq. 31 and Table 1), smc (eqs. 26-30), trajectory (eq. 32 and
others), probing (J_hat(0)), the baselines broyden, frozen and oracle, and controller, which composes them.
"""
