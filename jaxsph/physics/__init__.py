"""Physics: pure functions of the paper's equations (kernel Eq. 3, momentum and continuity Eqs. 4-5,
eddy viscosities Eqs. 8-9, non-discrete walls and solids, depth Eqs. 10-11), each with its equation
numbers in its docstrings; the coefficients' definitions; analytic solutions to check them against."""
