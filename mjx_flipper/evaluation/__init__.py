"""Scoring in C MuJoCo: a policy and its files (`policy`), one episode with its verdict and
ride (`rollout`, `metrics`), the held-out suite and the in-training probe (`heldout`), the
capability map (`capability`) and the paper's Tables 2-3 (`paper`)."""
