"""Scoring in C MuJoCo: a policy and its files (`policy`), one episode with its verdict and
ride (`rollout`, `metrics`), the held-out suite (`heldout` runs it, `heldout_report` its
statistics and files), the capability map (`capability`) and the paper's Tables 2-3
(`paper`)."""
