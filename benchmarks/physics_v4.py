"""Physics checks of a robot model in C MuJoCo: belts, creep, hull, and the fine capability map.

  python benchmarks/physics_v4.py --robot v4 --out benchmarks/out/physics_v4
  python benchmarks/physics_v4.py --robot v3 --variants base dt2.5 --out /tmp/v3

Writes `checks.md` (flat-ground speed of every pose, creep with the belts stopped on slopes,
contacts of a raised flipper's root, a block between the tracks) and `fine_map.csv` / `.md`:
the highest single step each pose climbs at 1 cm resolution (every lower step climbed too),
under each variant (start +-5 cm, yaw +-3 deg, half time step, 50 solver iterations, friction
0.6 / 1.0). tests/physics/test_physics.py asserts the claims on these functions.
"""

from __future__ import annotations

import csv
import dataclasses
import sys
from multiprocessing import get_context
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mjx_flipper.core import robot, robot_v4, world
from mjx_flipper.evaluation import capability  # noqa: E402
from mjx_flipper.io import errors, outdir
from mjx_flipper.physics import sim
from mjx_flipper.training import flags
from terrains import stairs as stairs_lib  # noqa: E402

ROBOTS = {"v3": robot.RobotConfig, "v4": robot_v4.RobotConfigV4}
VARIANTS = {
    "base": {}, "dx+5": {"dx": 0.05}, "dx-5": {"dx": -0.05}, "yaw+3": {"yaw": 3.0},
    "yaw-3": {"yaw": -3.0}, "dt2.5": {"cfg": {"timestep": 0.0025}},
    "it50": {"cfg": {"solver_iterations": 50, "ls_iterations": 50, "solver_tolerance": 1e-10}},
    "mu0.6": {"cfg": {"friction": 0.6}}, "mu1.0": {"cfg": {"friction": 1.0}},
}
POSE_SET = ("0/0", "45/45", "40/40", "40/20", "20/20", "40/0", "20/0", "40/-20", "40/-40",
            "20/-20", "20/-40", "0/-40", "seq")
FINE_RISES = tuple(round(h, 2) for h in np.arange(0.04, 0.50, 0.01))
ALL_POSES = tuple((f, r) for f in (40, 20, 0, -20, -40) for r in (40, 20, 0, -20, -40)) + (
    (45, 45),)


def preset_sim(cfg, pose, stair=None) -> sim.CpuSim:
  """A CpuSim on flat ground (or `stair`) with the flippers already at `pose` (deg), settled."""
  stair = stair or stairs_lib.stairs(1, 0.0, 0.3)
  cs = sim.CpuSim(stair, world.WorldConfig(robot=cfg, n_boxes=stair.n_boxes))
  angles = np.deg2rad([pose[0], pose[0], pose[1], pose[1]])
  cs.data.qpos[7:11] = angles
  cs.data.ctrl[cs.ids.front_flipper_actuators] = angles[:2]
  cs.data.ctrl[cs.ids.rear_flipper_actuators] = angles[2:]
  cs.model.geom_surfacevel[cs.ids.track_geoms] = 0.0
  mujoco.mj_forward(cs.model, cs.data)
  return cs


def flat_speed(cfg, pose, speed: float = 0.3) -> float:
  """Forward speed (m/s) on flat ground holding `pose`, from 2 s to 6 s."""
  cs = preset_sim(cfg, pose)
  hold = lambda t, m: sim.Command(*pose, speed=speed)
  cs.run(hold, 2.0)
  x0, t0 = cs.data.qpos[0], cs.data.time
  cs.run(hold, 4.0)
  return float((cs.data.qpos[0] - x0) / (cs.data.time - t0))


def creep(cfg, slope_deg: float, pose=(0, 0), cross: bool = False) -> float:
  """Speed (mm/s) the robot slides with its belts stopped on a slope (gravity tilted), from
  1 s to 11 s; facing uphill, or across the slope."""
  cs = preset_sim(cfg, pose)
  t = np.deg2rad(slope_deg)
  cs.model.opt.gravity[:] = ([0.0, -9.81 * np.sin(t), -9.81 * np.cos(t)] if cross else
                             [-9.81 * np.sin(t), 0.0, -9.81 * np.cos(t)])
  hold = lambda t_, m: sim.Command(*pose, speed=0.0)
  cs.run(hold, 1.0)
  q0 = cs.data.qpos[:2].copy()
  cs.run(hold, 10.0)
  return float(1000 * np.linalg.norm(cs.data.qpos[:2] - q0) / 10.0)


def flipper_ground_contacts(cfg, pose=(45, 45), seconds: float = 4.0) -> tuple[int, float]:
  """(contacts between a flipper and the floor, the most negative x force (N) any such contact
  puts on the robot) while driving at 0.3 m/s on flat ground: a raised flipper's root must not
  touch the ground apart from the track, let alone brake it."""
  cs = preset_sim(cfg, pose)
  floor = cs.model.geom("floor").id
  flipper_geoms = {g for g in range(cs.model.ngeom)
                   if cs.model.body(cs.model.geom_bodyid[g]).name in robot.FLIPPERS}
  count, worst = 0, 0.0
  force = np.zeros(6)

  def observe(d):
    nonlocal count, worst
    for i in range(d.ncon):
      c = d.contact[i]
      pair = {c.geom1, c.geom2}
      if floor in pair and pair & flipper_geoms:
        count += 1
        mujoco.mj_contactForce(cs.model, d, i, force)
        world_force = c.frame.reshape(3, 3).T @ force[:3]  # On geom2; flip if the robot is 1.
        on_robot = world_force if c.geom2 in flipper_geoms else -world_force
        worst = min(worst, float(on_robot[0]))
  cs.run(lambda t, m: sim.Command(*pose, speed=0.3), seconds, observer=observe)
  return count, worst


def hull_block(cfg, block_height: float = 0.16, seconds: float = 6.0) -> dict:
  """Drives flat (0/0) at a block between the tracks (0.2 m wide, 1 m long, 1 m ahead):
  {"hull_contacts": control ticks with a hull-block contact, "advance": how far (m) the base
  went (the block starts 1 m ahead of it), "max_z": highest base}."""
  stair = stairs_lib.stairs(1, 0.0, 0.3)
  wc = world.WorldConfig(robot=cfg, n_boxes=stair.n_boxes)
  spec = world.build_spec(wc)
  t = stair.terrain()
  for i, (pos, quat, size) in enumerate(zip(t.box_pos, t.box_quat, t.box_size)):
    g = spec.geom(world.box_name(i))
    g.pos, g.quat, g.size = pos, quat, size
  x0 = world.start_pose(stair, cfg)[0]
  spec.worldbody.add_geom(name="block", type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[0.5, 0.1, block_height / 2],
                          pos=[x0 + 1.0 + 0.5, 0, block_height / 2],
                          contype=robot.TERRAIN_CONTYPE, conaffinity=robot.TERRAIN_CONAFFINITY)
  m = spec.compile()
  d = mujoco.MjData(m)
  d.qpos[:7] = world.start_pose(stair, cfg)
  ids = world.Ids.of(m)
  m.geom_surfacevel[ids.track_geoms] = world.track_surfacevel(0.3, 0.0, cfg)
  block = m.geom("block").id
  hull_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(robot.BASE).id
                and m.geom_contype[g] and g not in set(ids.track_geoms)}
  ticks, max_z = 0, 0.0
  for _ in range(int(seconds / 0.1)):
    mujoco.mj_step(m, d, nstep=int(round(0.1 / m.opt.timestep)))
    if any(block in (c.geom1, c.geom2) and {c.geom1, c.geom2} & hull_geoms
           for c in d.contact[:d.ncon]):
      ticks += 1
    max_z = max(max_z, float(d.qpos[2]))
  return {"hull_contacts": ticks, "advance": round(float(d.qpos[0] - x0), 3),
          "max_z": round(max_z, 3)}


def _controller(pose: str) -> sim.Controller:
  if pose == "seq":
    return capability.front_up_rear_push()
  front, rear = (float(v) for v in pose.split("/"))
  return sim.fixed(front, rear)


def _fine_run(job) -> tuple:
  robot_name, pose, rise, variant = job
  v = VARIANTS[variant]
  cfg = dataclasses.replace(ROBOTS[robot_name](), **v.get("cfg", {}))
  r = capability.single_step(rise, _controller(pose), x_offset=v.get("dx", 0.0),
                             yaw_deg=v.get("yaw", 0.0), robot_cfg=cfg)
  return pose, rise, variant, r["outcome"]


def offset_run(job) -> tuple:
  """(pose, rise, outcome) of one single step from a start moved dx m and yawed yaw deg."""
  robot_name, pose, rise, dx, yaw = job
  r = capability.single_step(rise, _controller(pose), x_offset=dx, yaw_deg=yaw,
                             robot_cfg=ROBOTS[robot_name]())
  return pose, rise, r["outcome"]


def highest_climbed(outcomes: dict[float, str]) -> float:
  """The highest rise climbed with every lower rise of the scan climbed too (0 if none)."""
  best = 0.0
  for h in sorted(outcomes):
    if outcomes[h] != "success":
      break
    best = h
  return best


def fine_map(robot_name: str, poses, variants, rises=FINE_RISES, processes: int = 2):
  """{(variant, pose): highest step climbed} and the raw rows (pose, rise, variant, outcome)."""
  from tqdm import tqdm
  jobs = [(robot_name, p, h, v) for v in variants for p in poses for h in rises]
  with get_context("spawn").Pool(processes) as pool:
    rows = list(tqdm(pool.imap(_fine_run, jobs, chunksize=4), total=len(jobs),
                     desc="single steps", unit="run"))
  best = {(v, p): highest_climbed({h: o for pp, h, vv, o in rows if pp == p and vv == v})
          for v in variants for p in poses}
  return best, rows


BUILDING = tuple((r, t) for r in (0.14, 0.16, 0.18, 0.20) for t in (0.24, 0.28, 0.32))


def stair_ride(cfg, stair, pose: str, x_offset: float = 0.0, yaw_deg: float = 0.0,
               seconds: float = 40.0) -> str:
  """"success", "stall" or "tip" of holding `pose` (or the sequence) over a stair."""
  from mjx_flipper.core import reward
  cs = sim.CpuSim(stair, world.WorldConfig(robot=cfg, n_boxes=stair.n_boxes),
                  x_offset=x_offset, yaw=np.deg2rad(yaw_deg))
  limits = reward.RewardConfig()
  tr = cs.run(_controller(pose), seconds,
              stop=lambda m: cs.reached_goal(m) or sim.tipped(m, limits))
  if np.any(reward.tipped(limits, tr.roll, tr.pitch)):
    return "tip"
  return "success" if cs.reached_goal(cs.measurement()) else "stall"


def _stair_run(job) -> tuple:
  robot_name, pose, (rise, tread), direction, variant = job
  v = VARIANTS[variant]
  cfg = dataclasses.replace(ROBOTS[robot_name](), **v.get("cfg", {}))
  stair = stairs_lib.stairs(6, rise, tread, direction)
  return pose, rise, tread, direction, variant, stair_ride(
      cfg, stair, pose, v.get("dx", 0.0), v.get("yaw", 0.0))


def building_map(robot_name: str, poses, variants, processes: int = 2):
  """Rows (pose, rise, tread, direction, variant, outcome) over the 12 building stairs (6
  steps, rise 0.14-0.20 m, tread 0.24-0.32 m), climbed and descended."""
  from tqdm import tqdm
  jobs = [(robot_name, p, rt, d, v) for v in variants for p in poses for rt in BUILDING
          for d in ("climb", "descend")]
  with get_context("spawn").Pool(processes) as pool:
    return list(tqdm(pool.imap(_stair_run, jobs, chunksize=2), total=len(jobs),
                     desc="building stairs", unit="run"))


def main(argv=None) -> int:
  p = flags.Parser(prog="physics_v4.py", description=__doc__.splitlines()[0])
  p.add_argument("--robot", choices=sorted(ROBOTS), default="v4", help="physics v3 or v4")
  p.add_argument("--out", type=flags.out_path, default=Path("benchmarks/out/physics_v4"))
  p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS),
                 help="variants of the fine map (default all)")
  p.add_argument("--processes", type=flags.positive_int, default=2)
  a = p.parse_args(argv)
  outdir.claim(a.out, "benchmarks/physics_v4")
  cfg = ROBOTS[a.robot]()
  lines = [f"# Physics checks, robot {a.robot}", "", "| pose | flat speed at 0.3 m/s |",
           "|---|---|"]
  lines += [f"| {f}/{r} | {flat_speed(cfg, (f, r)):.4f} |" for f, r in ALL_POSES]
  lines += ["", "| belts stopped | 10 deg | 20 deg | 30 deg | 35 deg | 38 deg | 40 deg |",
            "|---|---|---|---|---|---|---|"]
  for label, kw in (("uphill, 0/0", {}), ("uphill, 45/45", {"pose": (45, 45)}),
                    ("cross slope, 0/0", {"cross": True})):
    lines.append(f"| {label} (mm/s) | " + " | ".join(
        f"{creep(cfg, s, **kw):.2f}" for s in (10, 20, 30, 35, 38, 40)) + " |")
  n, worst = flipper_ground_contacts(cfg)
  block = hull_block(cfg)
  lines += ["", f"- 45/45 driving on flat ground: {n} flipper-floor contacts, most negative x "
            f"force on the robot {worst:.1f} N", f"- 0.16 m block between the tracks: {block}"]
  (a.out / "checks.md").write_text("\n".join(lines) + "\n")
  print("\n".join(lines), flush=True)
  best, rows = fine_map(a.robot, POSE_SET, a.variants, processes=a.processes)
  with (a.out / "fine_map.csv").open("w", newline="") as f:
    w = csv.writer(f, lineterminator="\n")
    w.writerow(["pose", "rise", "variant", "outcome"])
    w.writerows(rows)
  table = ["| pose | " + " | ".join(a.variants) + " |", "|---" * (len(a.variants) + 1) + "|"]
  table += [f"| {p} | " + " | ".join(f"{best[(v, p)]:.2f}" for v in a.variants) + " |"
            for p in POSE_SET]
  (a.out / "fine_map.md").write_text("\n".join(table) + "\n")
  print("\n".join(table), flush=True)
  stair_variants = [v for v in a.variants if v in ("base", "dx-5", "yaw+3", "dt2.5", "mu0.6",
                                                   "mu1.0")]
  rows = building_map(a.robot, POSE_SET[:-1], stair_variants, processes=a.processes)
  with (a.out / "building.csv").open("w", newline="") as f:
    w = csv.writer(f, lineterminator="\n")
    w.writerow(["pose", "rise", "tread", "direction", "variant", "outcome"])
    w.writerows(rows)
  table = ["| pose | " + " | ".join(f"{v} up / down" for v in stair_variants) + " |",
           "|---" * (len(stair_variants) + 1) + "|"]
  for p in POSE_SET[:-1]:
    cells = []
    for v in stair_variants:
      n = {d: sum(r[5] == "success" for r in rows if r[0] == p and r[4] == v and r[3] == d)
           for d in ("climb", "descend")}
      cells.append(f"{n['climb']} / {n['descend']}")
    table.append(f"| {p} | " + " | ".join(cells) + " |")
  (a.out / "building.md").write_text("\n".join(table) + "\n")
  print("\n".join(table))
  print(f"wrote {a.out}")
  return 0


if __name__ == "__main__":
  errors.run(main)
