import os
import tempfile

# One persistent XLA compilation cache per test session, shared with the worker
# processes that the parallel tests spawn (they inherit the environment): a worker
# then loads the rollout its parent compiled instead of compiling it again.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="jaxsph-test-xla-"))
# every program, however quick to compile: jax-md alone compiles ~120 small ones on import,
# and each worker, notebook kernel and subprocess of the suite would compile them again
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

# The suite's time is mostly XLA:CPU compiling its programs, each run for a few hundred steps:
# without LLVM's costly optimisation passes the coupled model's fixtures compile ~25 % sooner
# and run no slower over their short runs (benchmarks/RESULTS.md). Tests only: the package
# itself and the benchmarks compile with XLA's defaults. A user's own XLA_FLAGS win.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")

import jax  # noqa: E402

# float64 is needed by the round-off tests; float32 cases still run in float32
# because every array is created with the case's dtype.
jax.config.update("jax_enable_x64", True)
os.environ.setdefault("JAXSPH_TEST", "1")

