#!/usr/bin/env bash
# Build the peer's environment for benchmarks/peer_dambreak.py: JAX-SPH 0.1.0 (PyPI, MIT) with its
# pinned jax/jaxlib 0.4.29, in its own virtual environment benchmarks/.venv-jax-sph (git-ignored).
# Its metadata says Requires-Python <=3.11, which pip reads as excluding 3.11.x patch releases, so its
# pinned dependencies are installed first and the wheel itself with --no-deps --ignore-requires-python.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${1:-.venv-jax-sph}
python3 -m venv "$VENV"
. "$VENV/bin/activate"
python -m pip install -q --upgrade pip
python -m pip install -q "jax[cpu]==0.4.29" "jaxlib==0.4.29" "numpy<2" "scipy<1.14" absl-py "h5py>=3.9" \
    "jraph>=0.0.6.dev0" "matscipy>=0.8" "omegaconf>=2.3" "pandas>=2.1.4" "pyvista>=0.42.2" matplotlib
python -m pip download -q "jax-sph==0.1.0" --no-deps --python-version 3.11 --only-binary=:all: -d "$VENV/wheels"
python -m pip install -q --no-deps --ignore-requires-python "$VENV"/wheels/jax_sph-0.1.0-py3-none-any.whl
python -c "import jax, jax_sph; print('jax', jax.__version__, 'jax_sph', jax_sph.__file__)"
