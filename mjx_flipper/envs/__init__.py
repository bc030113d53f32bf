"""Environments for learners of your own: the functional JAX env (`functional`, `reset` /
`step` on a pytree state, batched with `vmap`) and the Gymnasium env (`gym`, C MuJoCo)."""
