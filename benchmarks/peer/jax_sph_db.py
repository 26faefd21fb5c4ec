"""JAX-SPH's 2-D dam break as a JAX-SPH ``SimulationSetup`` (API of jax-sph 0.1.0), written for
benchmarks/peer_dambreak.py: tank L_wall x H_wall with n_walls layers of wall particles, a
water column L x H in its lower left corner, gravity -g_ext in y."""
import jax.numpy as jnp
import numpy as np

from jax_sph.case_setup import SimulationSetup
from jax_sph.utils import Tag, pos_box_2d, pos_init_cartesian_2d


class JAX_SPH_DB(SimulationSetup):  # load_case wants the file name in capitals
    def _box_size2D(self, n_walls):
        sp, dx = self.special, self.case.dx
        return np.array([sp.L_wall + 2 * n_walls * dx + sp.box_offset,
                         sp.H_wall + 2 * n_walls * dx + sp.box_offset])

    def _box_size3D(self, n_walls):
        raise NotImplementedError("the benchmark runs JAX-SPH's dam break in 2-D only")

    def _init_pos2D(self, box_size, dx, n_walls):
        sp = self.special
        fluid = n_walls * dx + pos_init_cartesian_2d(np.array([sp.L, sp.H]), dx)
        walls = pos_box_2d(np.array([sp.L_wall, sp.H_wall]), dx, n_walls)
        r = np.concatenate([np.asarray(walls), np.asarray(fluid)])
        tag = np.concatenate([np.full(len(walls), Tag.SOLID_WALL), np.full(len(fluid), Tag.FLUID)])
        return jnp.asarray(r), jnp.asarray(tag, dtype=int)

    def _init_pos3D(self, box_size, dx, n_walls):
        raise NotImplementedError

    def _init_walls_2d(self):
        return None

    def _init_walls_3d(self):
        return None

    def _init_velocity2D(self, r):
        return jnp.zeros_like(r)

    def _init_velocity3D(self, r):
        return jnp.zeros_like(r)

    def _external_acceleration_fn(self, r):
        return jnp.zeros_like(r).at[:, 1].set(-self.case.g_ext_magnitude)

    def _boundary_conditions_fn(self, state):
        wall = (state["tag"] == Tag.SOLID_WALL)[:, None]
        for k in ("u", "v", "dudt", "dvdt"):
            state[k] = jnp.where(wall, 0.0, state[k])
        state["p"] = jnp.where(wall[:, 0], 0.0, state["p"])
        return state
