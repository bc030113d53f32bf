"""A training run's directory: created safely, its logs (episodes.csv, heldout.csv), its
learning curve, and the checks a resume makes on what it finds there.

  config.json        what was trained (`run_config.config_dict`)
  checkpoints/       orbax, the newest two
  episodes.csv       one row per finished episode (`CSV_FIELDS`)
  heldout.csv        held-out greedy success during training (`HELDOUT_HEADER`)
  validation.csv     a population's members on the validation stream (`VALIDATION_HEADER`)
  learning_curve.png Fig. 8, with the held-out curve beside it
"""

from __future__ import annotations

import csv
import datetime
from pathlib import Path

import jax
import numpy as np

from mjx_flipper import agents
from mjx_flipper.core import spec as spec_lib
from mjx_flipper.io import errors, outdir

CSV_FIELDS = ("episode", "env", "direction", "rise", "tread", "decisions", "return", "success",
              "tipped", "bad", "sim_time")
HELDOUT_HEADER = "episode,heldout_success,stairs,wall_s"
# A population's members on the validation stream, the member it deployed then, and each
# member's Boltzmann T.
VALIDATION_HEADER = "episode,member,validation_success,stairs,deployed,temperature"


def new_run_dir(out: Path | None) -> tuple[Path, bool]:
  """Creates the output dir of a new run atomically (or takes an empty one the user made);
  refuses one that holds anything; None: a new runs/<timestamp>. Returns (dir, whether this
  call created it)."""
  if out is not None:
    try:
      out.mkdir(parents=True)
      return out, True
    except FileExistsError:
      if not out.is_dir():
        raise errors.InputError(f"--out {out} exists and is not a directory") from None
      if any(out.iterdir()):
        what = "a run" if (out / "config.json").exists() else "files"
        raise errors.InputError(f"--out {out} already holds {what}; use --resume {out} or "
                                "another --out") from None
    except OSError as e:
      raise errors.InputError(f"cannot create output dir {out}: {e.strerror}") from None
    return out, False
  stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
  for k in range(1, 1000):  # Two runs started in the same second get -2, -3, ...
    out = Path("runs") / (stamp if k == 1 else f"{stamp}-{k}")
    try:
      out.mkdir(parents=True)
      return out, True
    except FileExistsError:
      continue
    except OSError as e:
      raise errors.InputError(f"cannot create output dir {out}: {e.strerror}") from None
  raise errors.InputError("could not find a free runs/<timestamp> dir")


def write_episodes(path: Path, episodes, first_index: int) -> tuple[int, list]:
  """Appends the episodes that ended (done) in a chunk; returns (count, success flags)."""
  done = np.asarray(episodes.done)
  ticks, envs = np.nonzero(done)
  rows = []
  for k, (t, e) in enumerate(zip(ticks, envs)):
    get = lambda f: np.asarray(getattr(episodes, f))[t, e]
    rows.append((first_index + k, int(e), "climb" if get("direction") == 0 else "descend",
                 f"{get('rise'):.4f}", f"{get('tread'):.4f}", int(get("decisions")),
                 f"{get('ret'):.3f}", int(get("success")), int(get("tipped")), int(get("bad")),
                 f"{get('time'):.1f}"))
  with path.open("a", newline="") as f:
    csv.writer(f, lineterminator="\n").writerows(rows)  # LF throughout, as the header.
  return len(rows), [r[7] for r in rows]


def truncate_csv(path: Path, n_rows: int) -> None:
  """Drops episode rows written after the checkpoint being resumed (they will be redone)."""
  lines = path.read_text().splitlines(keepends=True) if path.exists() else []
  if not lines:
    lines = [",".join(CSV_FIELDS) + "\n"]
  if len(lines) - 1 < n_rows:  # Rows are written before the checkpoint that counts them.
    raise errors.InputError(f"{path} holds {len(lines) - 1} episodes, the checkpoint "
                            f"{n_rows}: the log was cut or replaced; put the whole log back to resume")
  outdir.write_atomic(path, "".join(lines[: n_rows + 1]))  # A full disk keeps the whole log.


def cut_after_episode(path: Path, episodes: int) -> None:
  """Drops the rows of a probe log (first column: episode) written after `episodes`: a resume
  redoes them."""
  if not path.exists():
    return
  head, *rows = path.read_text().splitlines(keepends=True) or [""]
  keep = [r for r in rows if r.split(",", 1)[0].strip().isdigit()
          and int(r.split(",", 1)[0]) <= episodes]
  outdir.write_atomic(path, head + "".join(keep))


def plot_learning_curve(csv_path: Path, png_path: Path, block: int | None,
                        heldout_csv: Path | None = None) -> None:
  """Fig. 8: decisions per episode vs episode, with a moving average; beside it, held-out
  greedy success vs episode when `heldout_csv` has rows."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  data = np.genfromtxt(csv_path, delimiter=",", names=True, dtype=None, encoding=None)
  data = np.atleast_1d(data)
  fig, ax = plt.subplots(figsize=(8, 3.5))
  if data.size:
    dec = data["decisions"].astype(float)
    ax.plot(data["episode"], dec, ".", ms=2, alpha=0.4, label="decisions")
    w = min(50, len(dec))
    ax.plot(data["episode"][w - 1:], np.convolve(dec, np.ones(w) / w, "valid"),
            label=f"moving average ({w})")
    if block:
      for b in range(block, int(data["episode"].max()) + 1, block):
        ax.axvline(b, color="grey", lw=0.5, ls="--")
  ax.set(xlabel="episode", ylabel="decisions per episode", title="Learning curve")
  if data.size:  # No episode finished yet: nothing to label.
    ax.legend(loc="upper left")
  if heldout_csv is not None and heldout_csv.exists():
    ho = np.atleast_1d(np.genfromtxt(heldout_csv, delimiter=",", names=True))
    if ho.size:
      right = ax.twinx()
      right.plot(ho["episode"], ho["heldout_success"], "o-", color="tab:green",
                 label="held-out greedy success")
      right.set(ylabel="held-out success", ylim=(0, 1))
      right.legend(loc="upper right")
  fig.tight_layout()
  with outdir.atomic(png_path) as tmp:
    fig.savefig(tmp, dpi=120)
  plt.close(fig)


def check_run_files(run: Path) -> None:
  """Refuses a resume whose run files are not what train writes (checked before any work:
  a damaged heldout.csv must not surface after all the training is done)."""
  ckpts = run / "checkpoints"
  if ckpts.exists() and not ckpts.is_dir():
    raise errors.InputError(f"--resume {run}: checkpoints is not a directory")
  for name, header in (("episodes.csv", ",".join(CSV_FIELDS)), ("heldout.csv", HELDOUT_HEADER)):
    path = run / name
    if not path.exists():
      continue
    if not path.is_file():
      raise errors.InputError(f"--resume {run}: {name} is not a regular file")
    try:
      with path.open("rb") as f:
        first = f.readline().decode("utf-8").rstrip("\r\n")
    except (OSError, UnicodeDecodeError):
      first = None
    if first not in (header, ""):
      raise errors.InputError(f"--resume {run}: {name} is not this run's log (its first line "
                              f"is not {header!r}); move it away to resume")


def check_checkpoint_matches(out: Path, tick: int, train, env, num_envs: int, cfg,
                             agent) -> None:
  """Refuses a checkpoint that config.json does not describe (edited, or another run's)."""
  held = int(np.shape(env.action)[0])
  if held != num_envs:
    raise errors.InputError(f"{out / 'config.json'}: num_envs {num_envs}, but checkpoint "
                            f"{tick} holds {held} envs; not this run's checkpoint")
  want = jax.eval_shape(lambda: agents.init_state(agent, jax.random.PRNGKey(0),
                                                 cfg.state.n_states, spec_lib.N_ACTIONS, num_envs))
  for (path, w), h in zip(jax.tree_util.tree_flatten_with_path(want)[0],
                          jax.tree.leaves(train.agent)):
    if tuple(w.shape) != tuple(np.shape(h)):
      raise errors.InputError(f"{out / 'config.json'}: its state spec needs the agent's "
                              f"{jax.tree_util.keystr(path)} of shape {tuple(w.shape)}, checkpoint "
                              f"{tick} holds {tuple(np.shape(h))}")


def history(out: Path) -> str:
  """What a run dir records of training done ("12 episodes in episodes.csv"), or ""."""
  for name in ("episodes.csv", "heldout.csv"):
    try:
      rows = (out / name).read_bytes().count(b"\n") - 1
    except OSError:
      continue
    if rows > 0:
      return f"{rows} rows of {name}"
  return ""
