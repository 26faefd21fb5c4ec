import atexit
import os
import shutil
import tempfile

# One persistent XLA compilation cache per test session, shared with the worker
# processes that the parallel tests spawn (they inherit the environment): a worker
# then loads the rollout its parent compiled instead of compiling it again.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the parent's, in a worker
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxsph-test-xla-")
    # removed when the process that made it ends (after its workers)
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
# every program, however quick to compile: a run's set-up compiles hundreds of small ones,
# and each worker, notebook kernel and subprocess of the suite would compile them again
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402

# float64 is needed by the round-off tests; float32 cases still run in float32
# because every array is created with the case's dtype.
jax.config.update("jax_enable_x64", True)
os.environ.setdefault("JAXSPH_TEST", "1")

