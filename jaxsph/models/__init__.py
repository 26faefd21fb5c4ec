"""Models: a case's set-up, the compiled step chunk and what a run observes for the SPH model (2-D
and 3-D) and its batches, the 2-D/3-D coupling and its return, and the 1-D model; each hands a
``Program`` to the run loop (:mod:`jaxsph.loop.driver`)."""
