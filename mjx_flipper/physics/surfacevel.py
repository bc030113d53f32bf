"""Geom surface velocity (`surfacevel`, the robot's tracks) for MJX's JAX implementation.

C MuJoCo and MJX-Warp move a geom's surface; MJX-JAX 3.17 accepts the model and silently
ignores it (nothing moves). C adds the relative surface velocity of the two geoms, in the
contact frame's tangent plane, to the contact rows' constraint velocity before it computes the
reference acceleration (`mj_addSurfaceVel` in engine_core_constraint.c):

  pyramidal edge pair k:  efc_vel += +-mu_k * (frame_k . (sigma_2 - sigma_1)),
  aref = -B * efc_vel - K * I * pos,

so the shim adds -B * (that velocity) to MJX's `efc_aref` of each active contact's rows, right
after MJX builds its constraints, and otherwise runs MJX's own step. Pyramidal cones with
condim 3 only (what this project's world uses); `step` refuses anything else.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import constraint as mjx_constraint
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import sensor as mjx_sensor
from mujoco.mjx._src import solver as mjx_solver


def _contact_aref_offset(m: mjx.Model, d: mjx.Data, surfacevel: jax.Array) -> jax.Array:
  """-B * surface velocity for each contact's 4 pyramidal rows: (ncon, 4)."""

  def one(c):
    rel = jnp.zeros(3)
    for side, sign in ((0, -1.0), (1, 1.0)):
      g = c.geom[side]
      rot = d.geom_xmat[g]
      lin = rot @ surfacevel[g, :3]
      ang = rot @ surfacevel[g, 3:]
      rel = rel + sign * (lin + jnp.cross(ang, c.pos - d.geom_xpos[g]))
    tangent = c.frame[1:3] @ rel  # No normal push: the frame's first row is dropped.
    mu = c.friction[:2]
    dvel = jnp.stack([mu[0] * tangent[0], -mu[0] * tangent[0],
                      mu[1] * tangent[1], -mu[1] * tangent[1]])
    pos = c.dist - c.includemargin
    _, b, _ = mjx_constraint._kbi(m, c.solref, c.solimp, pos)  # pylint: disable=protected-access
    return -b * dvel * (pos < 0)

  return jax.vmap(one)(d._impl.contact)  # pylint: disable=protected-access


def add_to_constraints(m: mjx.Model, d: mjx.Data, surfacevel: jax.Array) -> mjx.Data:
  """`d` with the surface velocity (ngeom, 6) added to its contact rows' reference accelerations.

  Call after MJX built the constraints (`fwd_position`), before the solver.
  """
  impl = d._impl  # pylint: disable=protected-access
  ncon = impl.contact.dist.shape[0]
  if ncon == 0:
    return d
  offset = _contact_aref_offset(m, d, surfacevel).reshape(-1)
  # Contact rows come last, 4 per condim-3 contact in contact order (`make_efc_address`).
  return d.tree_replace({"_impl.efc_aref": impl.efc_aref.at[-4 * ncon:].add(offset)})


def check_supported(m: mjx.Model, d: mjx.Data) -> None:
  """Raises if the world has contacts the shim does not cover (only pyramidal condim 3)."""
  dim = np.asarray(d._impl.contact.dim)  # pylint: disable=protected-access
  if m.opt.cone != mjx.ConeType.PYRAMIDAL or np.any(dim != 3):
    raise NotImplementedError("the surfacevel shim covers pyramidal condim-3 contacts only")


def step(m: mjx.Model, d: mjx.Data, surfacevel: jax.Array) -> mjx.Data:
  """`mjx.step` (JAX impl, implicitfast) with geom surface velocities `surfacevel` (ngeom, 6)."""
  check_supported(m, d)
  if m.opt.integrator != mjx.IntegratorType.IMPLICITFAST:
    raise NotImplementedError("the surfacevel shim steps the implicitfast integrator only")
  d = mjx_forward.fwd_position(m, d)
  d = add_to_constraints(m, d, surfacevel)
  d = mjx_sensor.sensor_pos(m, d)
  d = mjx_forward.fwd_velocity(m, d)
  d = mjx_sensor.sensor_vel(m, d)
  d = mjx_forward.fwd_actuation(m, d)
  d = mjx_forward.fwd_acceleration(m, d)
  if d._impl.efc_J.size == 0:  # pylint: disable=protected-access
    d = d.replace(qacc=d.qacc_smooth)
  else:
    d = mjx_solver.solve(m, d)
    d = mjx_sensor.sensor_acc(m, d)
  return mjx_forward.implicit(m, d)
