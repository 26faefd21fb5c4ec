import os

import jax

# float64 is needed by the round-off tests; float32 cases still run in float32
# because every array is created with the case's dtype.
jax.config.update("jax_enable_x64", True)
os.environ.setdefault("JAXSPH_TEST", "1")
