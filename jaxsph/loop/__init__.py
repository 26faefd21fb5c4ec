"""The run loop every model shares (:mod:`jaxsph.loop.driver`: chunks, re-allocation on overflow,
faults, checkpoints, interrupts, progress), and what it needs: signals as stops, the memory
estimate that refuses a case before allocation, per-run precision, compilation."""
