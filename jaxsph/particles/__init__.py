"""Particles: the pytree states and parameters, the initial lattice, and the neighbour lists (one
builder interface on jax-md's neighbour-list types)."""
