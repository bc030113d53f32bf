"""Plug-in of the steep-stair study (experiments/RESULTS.md, 2026-12-21): the deploy
mix with the `steep` family (`terrains/families.py`: 5-8 steps of 0.17-0.21 m on 0.23-0.27 m
treads, at and past a residential code's steepest) mixed in at 0.1, i.e. 1 episode in 11.

  PYTHONPATH=experiments MJX_FLIPPER_PLUGINS=steep_stairs python -m mjx_flipper.train \
      --terrain mix-steep --state-spec tuned --agent tuned --schedule mixed ...
"""

from terrains import families

families.register_mix("mix-steep", {**families.MIX, "steep": 0.1})
