"""formation_jax: batched, differentiable formation control of marine surface vessels.

Implements the three formation-control designs of Thorvaldsen (NTNU, 2011) as pure
JAX functions over equinox pytrees, integrated with diffrax.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
