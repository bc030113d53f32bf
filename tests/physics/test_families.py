"""Terrain families: NumPy and JAX draw the same distributions, one-way families
keep their direction, the mix keeps its proportions, every stair fits the world."""

import jax
import numpy as np
import pytest

from mjx_flipper.core import randomize, task, world
from terrains import catalog, families, shapes, stairs

N = 2000


def _draw(terrain: str, schedule: str = "mixed"):
  cfg = task.EnvConfig(terrain=terrain, schedule=schedule,
                       world=world.WorldConfig(n_boxes=randomize.n_boxes_for(terrain)))
  s = randomize.sample_stairs(cfg, jax.random.PRNGKey(3), N, 0)
  return cfg, tuple(np.asarray(x) for x in s)[:4]  # (n_steps, rise, tread, direction)


@pytest.mark.parametrize("name", list(families.FAMILIES))
def test_jax_draws_stay_in_the_family_and_cover_its_step_counts(name):
  fam = families.FAMILIES[name]
  _, (n_steps, rise, tread, direction) = _draw(name)
  assert set(np.unique(n_steps)) == set(range(fam.steps[0], fam.steps[1] + 1))
  assert fam.rise[0] <= rise.min() and rise.max() <= fam.rise[1]
  assert fam.rise[0] + 0.9 * (fam.rise[1] - fam.rise[0]) < rise.max()  # The range is used.
  if fam.slope_deg is None:
    assert fam.tread[0] <= tread.min() + 1e-6 and tread.max() <= fam.tread[1] + 1e-6
  else:  # A ramp: its run follows from a uniform angle.
    angle = np.rad2deg(np.arctan2(rise, tread))
    assert fam.slope_deg[0] - 1e-3 <= angle.min() and angle.max() <= fam.slope_deg[1] + 1e-3
    assert np.mean(angle < np.mean(fam.slope_deg)) == pytest.approx(0.5, abs=0.05)
  names = {task.CLIMB: "climb", task.DESCEND: "descend"}
  assert {names[int(d)] for d in np.unique(direction)} == set(fam.directions)


def test_one_way_families_keep_their_direction_under_any_schedule():
  for schedule in ("paper", "climb", "descend", "mixed"):
    _, (_, _, _, up) = _draw("steps", schedule)
    _, (_, _, _, down) = _draw("drops", schedule)
    assert (up == task.CLIMB).all() and (down == task.DESCEND).all()
  _, (_, _, _, kerbs) = _draw("kerbs", "descend")
  assert (kerbs == task.DESCEND).all()  # A two-way family follows the schedule.


def test_the_mix_draws_its_families_in_the_documented_proportions():
  _, (n_steps, rise, tread, direction) = _draw("mix")
  # Only `steps` and `ledges` climb a single step (ledges only 0.30-0.40 m), only `drops`
  # descends one, only `kerbs` has 2-3 steps and only `random` treads under 0.24 m.
  up = (n_steps == 1) & (direction == task.CLIMB)
  band = (rise >= 0.30) & (rise <= 0.40)
  mix = families.MIX
  shares = {"steps+ledges": (np.mean(up), mix["steps"] + mix["ledges"]),
            "0.30-0.40 m up": (np.mean(up & band), mix["ledges"] + mix["steps"] * 0.10 / 0.45),
            "drops": (np.mean((n_steps == 1) & (direction == task.DESCEND)), mix["drops"]),
            "kerbs": (np.mean((n_steps >= 2) & (n_steps <= 3)), mix["kerbs"]),
            "random": (np.mean(tread < 0.24), mix["random"])}
  for name, (share, expected) in shares.items():
    assert abs(share - expected) < 0.04, (name, share, expected)
  assert abs(sum(families.MIX.values()) - 1.0) < 1e-9


def test_a_registered_mix_draws_its_families_by_weight_in_jax_and_numpy():
  """`register_mix`: a mix of `steps` (one step up) 3 and `drops` (one step down) 1 draws
  three climbs to a descent in both samplers, sizes its world for its members and is probed
  on them while it trains."""
  from mjx_flipper.evaluation import heldout
  name = "test-mix-steps-drops"
  families.register_mix(name, {"steps": 3, "drops": 1})
  try:
    assert name in randomize.terrains() and families.n_boxes(name) == stairs.RANDOM_STEPS
    _, (n_steps, rise, _, direction) = _draw(name)
    assert (n_steps == 1).all()
    assert np.mean(direction == task.CLIMB) == pytest.approx(0.75, abs=0.03)
    down = direction == task.DESCEND  # Drops' own rises only: a member keeps its numbers.
    assert rise[down].min() >= 0.10 and rise[down].max() <= 0.35
    rng = np.random.default_rng(0)
    drawn = [families.sample(name, rng).direction for _ in range(400)]
    assert drawn.count("climb") / 400 == pytest.approx(0.75, abs=0.06)
    assert families.sample(name, rng, "descend").rise >= 0.10  # Only drops go down.
    assert heldout.probe_families(name) == ("steps", "drops")
    assert heldout.probe_families("mix") == heldout.SUITE_FAMILIES
  finally:
    families.MIXES.pop(name)
  for weights, match in (({"steps": 1, "no-such": 1}, "no family 'no-such'"),
                         ({"steps": 0}, "> 0"), ({"steps": float("inf")}, "finite"),
                         ({"steps": float("nan")}, "finite"), ({"steps": "1"}, "number"),
                         ({}, "dict of family weights"), ({"mix": 1}, "no family")):
    with pytest.raises(ValueError, match=match):
      families.register_mix("test-bad-mix", weights)
  with pytest.raises(ValueError, match="new name"):
    families.register_mix("kerbs", {"steps": 1})
  assert "test-bad-mix" not in families.names()


def test_jax_box_centres_are_the_numpy_stairs():
  cfg, (n_steps, rise, tread, direction) = _draw("mix")
  zero = np.zeros_like(n_steps)
  centers = np.asarray(randomize.terrain_of(
      task.Stairs(*(jax.numpy.asarray(x) for x in (n_steps, rise, tread, direction, zero, zero))),
      cfg.world.n_boxes).box_pos)
  for i in np.flatnonzero(n_steps == 10)[:3].tolist() + np.flatnonzero(n_steps == 1)[:3].tolist():
    s = stairs.stairs(int(n_steps[i]), float(rise[i]), float(tread[i]),
                      "climb" if direction[i] == task.CLIMB else "descend",
                      n_boxes=cfg.world.n_boxes)
    np.testing.assert_allclose(centers[i], s.box_centers(), atol=1e-5)


@pytest.mark.parametrize("name", ["gaps", "ramps", "rubble", "blocks"])
def test_jax_box_poses_are_the_numpy_terrains_of_every_kind(name):
  """The MJX worlds' boxes (positions, orientations and sizes) are the C worlds' (`shapes`,
  one formula), and each sits where its kind says: the ridge tops, the ramp's slope, the gap,
  the blocks on the floor."""
  from mjx_flipper.training import cpu_backend
  cfg = task.EnvConfig(terrain=name, schedule="mixed",
                       world=world.WorldConfig(n_boxes=randomize.n_boxes_for(name)))
  drawn = randomize.sample_stairs(cfg, jax.random.PRNGKey(5), 64, 0)
  batched = jax.tree.map(np.asarray, randomize.terrain_of(drawn, cfg.world.n_boxes))
  for i in range(0, 64, 9):
    s = cpu_backend._stair(jax.device_get(drawn), i, cfg.world.n_boxes)
    assert s.kind == families.FAMILIES[name].kind
    for field, atol in zip(shapes.Terrain._fields, (2e-5, 1e-6, 1e-6, 1e-6, 1e-5)):
      np.testing.assert_allclose(getattr(batched, field)[i], getattr(s.terrain(), field),
                                 atol=atol, err_msg=field)
    x = np.linspace(-1.0, s.last_edge + 1.0, 50)
    h = s.height_at(x)
    assert 0.0 <= h.min() and h.max() <= s.rise + 1e-6
    if s.kind == "gap":
      assert h[x < 0].min() == pytest.approx(s.rise) and h[(x > 0.01) & (x < s.tread - 0.01)].max() == 0
    if s.kind == "rubble":
      assert s.n_steps >= 4 and 0.03 <= h.max() <= s.rise + 1e-6
    if s.kind == "blocks":  # Each block stands on the floor, its own size.
      used = s.box_sizes()[:s.n_steps]
      assert np.all(used[:, 2] * 2 >= 0.03 - 1e-6) and np.all(used[:, 2] * 2 <= s.rise + 1e-6)
      assert np.all((used[:, :2] * 2 >= 0.10 - 1e-6) & (used[:, :2] * 2 <= 0.40 + 1e-6))
      np.testing.assert_allclose(s.box_centers()[:s.n_steps, 2], used[:, 2], atol=1e-6)
      assert len({tuple(np.round(u, 4)) for u in used}) == s.n_steps  # Sizes differ.
      assert np.all(s.box_sizes()[s.n_steps:] == [2.0, 1.5, 1.5])  # Parked: the model's.


def test_c_worlds_compile_each_block_with_its_size():
  """A C world of blocks is compiled with each box's size, pose and bounds (what MJX batches
  in `randomize.size_fields`): rays cast down the lane's centre line meet the heights
  `height_at` gives, and the MJX fields equal the compiled model's."""
  import mujoco
  from mujoco import mjx

  from mjx_flipper.physics import mjx_worlds
  s = families.sample("blocks", np.random.default_rng(0))  # Blocks across its centre line.
  cfg = world.WorldConfig(n_boxes=s.n_boxes)
  m = world.compile_with_stair(cfg, s)
  d = mujoco.MjData(m)
  d.qpos[0] = -20.0  # The robot out of the rays' way.
  mujoco.mj_forward(m, d)
  xs = np.linspace(-0.5, s.last_edge + 0.5, 300)
  hit = [2.0 - mujoco.mj_ray(m, d, np.array([x, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]), None,
                             1, -1, np.array([-1], np.int32)) for x in xs]
  np.testing.assert_allclose(hit, s.height_at(xs), atol=1e-4)
  assert np.max(hit) > 0.03 and np.mean(np.asarray(hit) > 0) > 0.1  # Blocks on the line.
  ids = world.Ids.of(m)
  one = randomize.stairs_of([s])
  for impl in mjx_worlds.IMPLS:
    if impl == "warp":
      pytest.importorskip("warp")
    mx = mjx.put_model(world.build_model(cfg), impl=impl)
    fields = randomize.size_fields(mx, ids.box_geoms, randomize.terrain_of(one, s.n_boxes).box_size)
    np.testing.assert_allclose(fields["geom_size"][0], m.geom_size, atol=1e-6)
    np.testing.assert_allclose(fields["geom_rbound"][0], m.geom_rbound, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(fields["geom_aabb"][0]).reshape(m.ngeom, 6),
                               m.geom_aabb, atol=1e-6)


def test_numpy_draws_and_catalog_names():
  rng = np.random.default_rng(0)
  for name, fam in families.FAMILIES.items():
    for _ in range(20):
      s = families.sample(name, rng)
      assert s.direction in fam.directions and s.n_boxes == families.n_boxes(name)
      assert fam.steps[0] <= s.n_steps <= fam.steps[1] and fam.rise[0] <= s.rise <= fam.rise[1]
  assert families.n_boxes("mix") == 10 and families.n_boxes("kerbs") == stairs.RANDOM_STEPS
  with pytest.raises(ValueError, match="no climb"):
    catalog.stair("drops", "climb")
  assert catalog.stair("drops", "descend").direction == "descend"
  with pytest.raises(ValueError, match="direction must be one of"):
    catalog.stair("lidar", "up")  # It read as a descent once.
  assert catalog.stair("mix", "climb", seed=4).direction == "climb"
  a, b = catalog.stair("building", "climb", seed=1), catalog.stair("building", "climb", seed=1)
  np.testing.assert_array_equal(a.box_centers(), b.box_centers())
  from mjx_flipper.evaluation import paper
  assert paper.cells(["steps", "kerbs"], ("climb", "descend")) == [
      ("steps", "climb"), ("kerbs", "climb"), ("kerbs", "descend")]


@pytest.mark.slow
def test_which_pose_climbs_a_step_depends_on_its_height_and_ledges_are_past_the_robot():
  """Physics v4 (benchmarks/RESULTS.md, its 1 cm map with start, yaw, time-step and friction
  neighbours): flat flippers, the suite's best single pose, climb to 0.20-0.26 m and front up
  with rear down (40/-40) to 0.28-0.34 m, so a 0.28 m step needs the pose changed; at 0.36 and
  0.39 m (the ledges) no fixed pose climbs and neither does the scripted front-up / rear-push
  sequence (0.30-0.31 m): the ledges are past this robot."""
  import itertools

  from mjx_flipper.core import spec
  from mjx_flipper.evaluation import capability, heldout
  from mjx_flipper.physics import sim
  step = stairs.stairs(1, 0.28, families.SINGLE_STEP_TREAD)
  cs = sim.CpuSim(step)
  z0 = cs.measurement().pos[2]
  cs.run(sim.fixed(40.0, -40.0), 40.0, stop=cs.reached_goal)
  m = cs.measurement()
  assert cs.reached_goal(m) and not sim.tipped(m, task.EnvConfig().reward)
  assert m.pos[2] - z0 > 0.28 - 0.02  # It rose by the step.
  assert not heldout.passes(step, sim.fixed(0.0, 0.0))
  for rise in (0.36, 0.39):
    ledge = stairs.stairs(1, rise, families.SINGLE_STEP_TREAD)
    assert not any(heldout.passes(ledge, sim.fixed(f, r))
                   for f, r in itertools.product(spec.FLIPPER_ANGLES, spec.FLIPPER_ANGLES))
    assert not heldout.passes(ledge, capability.front_up_rear_push())


def test_gymnasium_env_draws_from_a_family():
  from mjx_flipper.core import spec
  from mjx_flipper.envs.gym import FlipperStairsEnv
  env = FlipperStairsEnv(task.EnvConfig(state=spec.TINY), terrain="steps")
  for k in range(3):
    env.reset(seed=k)
    s = env._sim.stair
    assert s.direction == "climb" and s.n_steps == 1 and 0.05 <= s.rise <= 0.5
  env = FlipperStairsEnv(task.EnvConfig(state=spec.TINY), terrain="mix")
  kinds = set()
  for k in range(12):
    env.reset(seed=k)
    kinds.add((env._sim.stair.n_steps, env._sim.stair.direction))
  assert len(kinds) >= 4  # Several families: single steps up and down, multi-step stairs.


def test_drive_opens_every_terrain_family():
  from mjx_flipper import drive
  assert drive.terrain("drops").direction == "descend"
  assert drive.terrain("building", seed=2).n_steps >= 5
  assert drive.terrain("ledges").rise >= 0.30


def _ride(stair, front, rear, seconds=30.0):
  """(reached the goal, base positions (n, 3)) of the robot holding (front, rear) on `stair`."""
  from mjx_flipper.physics import sim
  cs = sim.CpuSim(stair, world.WorldConfig(n_boxes=stair.n_boxes))
  tr = cs.run(sim.fixed(front, rear), seconds, 0.1, stop=cs.reached_goal)
  return cs.reached_goal(cs.measurement()), tr.pos


def test_a_robot_climbs_a_ramp_and_bridges_a_gap_only_where_its_flippers_let_it():
  """Physics of the new kinds (C MuJoCo; the outcomes MJX matches in test_mjx_parity): a 20
  deg ramp is climbed flat (the base rises by the ramp's height); a 0.55 m ditch is bridged
  with flat flippers (the base never drops into it) but not with both pairs pointing down
  (the front tips catch in the ditch and the robot stalls on the near side; the same from
  0.50 to 0.60 m wide; from 0.66 m the 1.22 m robot drops in with flat flippers too); a 41 deg
  ramp needs the rear flippers down, flat ones do not get up it (the same from 40 to 43 deg,
  and at 41 deg from starts moved +-5 cm or turned +-3 deg; flat ones climb 38 deg)."""
  ramp = stairs.terrain("ramp", 1, 0.40, 0.40 / np.tan(np.deg2rad(20)), "climb", n_boxes=5)
  ok, pos = _ride(ramp, 0.0, 0.0)
  assert ok and pos[-1, 2] - pos[0, 2] > 0.40 - 0.02
  gap = stairs.terrain("gap", 1, 0.30, 0.55, "climb", n_boxes=5)
  ok, pos = _ride(gap, 0.0, 0.0)
  assert ok and pos[:, 2].min() > pos[0, 2] - 0.05  # Over the ditch, never in it.
  ok, pos = _ride(gap, -40.0, -40.0)
  assert not ok and pos[:, 0].max() < gap.tread  # Never across.
  steep = stairs.terrain("ramp", 1, 0.45, 0.45 / np.tan(np.deg2rad(41)), "climb", n_boxes=5)
  assert _ride(steep, 0.0, -40.0)[0] and not _ride(steep, 0.0, 0.0)[0]


@pytest.mark.parametrize("name", ["gaps", "ramps", "rubble", "blocks"])
def test_every_new_family_trains_on_the_cpu_backend(name):
  from mjx_flipper.core import spec
  from mjx_flipper.training import cpu_backend, trainer
  cfg = task.EnvConfig(state=spec.TINY, terrain=name, schedule="mixed",
                       world=world.WorldConfig(n_boxes=randomize.n_boxes_for(name)))
  backend = cpu_backend.CpuBackend(cfg, 2, threads=2)
  carry, progress = trainer.fit(backend, backend.init(jax.random.PRNGKey(1)), episodes=2,
                                chunk=50)
  assert progress.episodes >= 2 and int(carry.train.counters.decisions) > 0
  kind = families.FAMILIES[name].kind
  from terrains import shapes
  assert (np.asarray(carry.env.stair.kind) == shapes.KINDS.index(kind)).all()


def test_the_drive_viewer_and_the_gym_env_open_the_new_families():
  import gymnasium

  import mjx_flipper.envs.gym  # noqa: F401  Registers FlipperStairs-v0.
  from mjx_flipper import drive
  from mjx_flipper.physics import sim
  ramp = drive.terrain("ramps")
  assert ramp.kind == "ramp"
  cs, _ = drive.run_script(ramp, drive.parse_script("forward 14s"), sim.fixed(45.0, 45.0))
  m = cs.measurement()
  up = ramp.direction == "climb"
  assert cs.reached_goal(m) and (m.pos[2] > ramp.rise if up else m.pos[2] < ramp.rise)
  blocks = drive.terrain("blocks")
  cs, _ = drive.run_script(blocks, drive.parse_script("forward 30s"), sim.fixed(-20.0, 20.0))
  assert blocks.kind == "blocks" and cs.reached_goal(cs.measurement())
  env = gymnasium.make("FlipperStairs-v0", terrain="gaps")
  obs, info = env.reset(seed=0)
  assert 0.10 <= info["stair_tread"] <= 0.40  # The ditch's width.
  assert env.unwrapped._sim.measurement().pos[2] > info["stair_rise"]  # On the near platform.
  env.close()


def test_the_steep_study_plugin_is_the_deploy_mix_with_steep_stairs_at_one_in_eleven():
  """experiments/steep_stairs.py (the 2026-12-21 study): `mix-steep` draws `steep`
  stairs in 1 episode of 11 and the mix's families in their proportions otherwise."""
  import importlib
  import sys
  from pathlib import Path
  sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
  try:
    importlib.import_module("steep_stairs")
    assert families.members("mix-steep") == {**families.MIX, "steep": 0.1}
    assert families.n_boxes("mix-steep") == 10
    _, (n_steps, rise, tread, _) = _draw("mix-steep")
    # Only steep has treads in [0.23, 0.24) m (random's are under 0.2, the others' 0.24 and
    # up): a quarter of steep's tread range, so 1/4 of its 0.1 / 1.1 of the draws.
    short = (tread >= 0.23) & (tread < 0.24)
    assert np.mean(short) == pytest.approx(0.1 / 1.1 / 4, abs=0.012)
    assert (rise[short] >= 0.17).all() and (rise[short] <= 0.21).all()
  finally:
    sys.path.pop(0)
    sys.modules.pop("steep_stairs", None)
    families.MIXES.pop("mix-steep", None)
