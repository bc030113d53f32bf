"""A training run: the jitted tick (`train_tick`), the backends that step it (`backends`,
`cpu_backend`, `mjx_backend`), the host loop (`trainer`, `training_run`), the run directory
and its logs (`runs`), config.json (`run_config`), orbax checkpoints (`checkpoint`), what a
run deploys (`policy_files`), the in-training probe (`heldout_probe`) and the flags the
commands share (`flags`)."""
