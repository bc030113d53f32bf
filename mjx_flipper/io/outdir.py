"""Output directories a command owns: one process at a time (an advisory lock on the
directory itself, so no lock file is left behind), and files written into them whole or not at
all (`atomic`)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from mjx_flipper.io import errors


def lock(out: Path, command: str) -> int:
  """Holds a lock on the directory `out` for this process's lifetime (the lock goes with the
  process, however it ends); `errors.InputError` if `out` is not writable or another
  process holds it."""
  import fcntl
  try:
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
  except OSError as e:
    raise errors.InputError(f"output dir {out} is not usable ({e.strerror})") from None
  if not os.access(out, os.W_OK):
    os.close(fd)
    raise errors.InputError(f"output dir {out} is not writable (Permission denied)")
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except OSError:
    os.close(fd)
    raise errors.InputError(f"another {command} process is using {out}") from None
  return fd


def partial(path: Path) -> Path:
  """A new, empty file beside `path` where it is written before it is complete: hidden, with
  its suffix, and a name of its own (created exclusively), so that it never replaces a file
  of the user's or another writer's temporary."""
  import tempfile
  path = Path(path)
  fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".partial{path.suffix}",
                              dir=path.parent)
  # mkstemp makes it private (0600); the file it becomes is an ordinary one, as `open` makes.
  umask = os.umask(0)
  os.umask(umask)
  os.fchmod(fd, 0o666 & ~umask)
  os.close(fd)
  return Path(name)


@contextlib.contextmanager
def atomic(path: Path, exclusive: bool = False) -> Iterator[Path]:
  """A temporary file beside `path` to write, renamed onto `path` once written: a full disk
  keeps the old file whole, never a cut one, and leaves no temporary behind. The temporary
  keeps the suffix (matplotlib picks the format by it). An OSError names `path`.
  `exclusive`: `path` must not exist when the file is complete (FileExistsError if another
  writer put it there first): a new file, never a replaced one."""
  path = Path(path)
  try:
    tmp = partial(path)
  except OSError as e:
    raise OSError(e.errno, e.strerror, str(path)) from None
  try:
    yield tmp
    if exclusive:
      os.link(tmp, path)  # Fails if `path` exists, a dangling symlink included.
      tmp.unlink()
    else:
      os.replace(tmp, path)
  except FileExistsError:
    tmp.unlink(missing_ok=True)
    raise
  except OSError as e:
    tmp.unlink(missing_ok=True)
    raise OSError(e.errno, e.strerror, str(path)) from None
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise


@contextlib.contextmanager
def result_set(out: Path) -> Iterator[Path]:
  """A fresh hidden dir inside `out` to write a set of result files into; once all are
  written they are renamed into `out` (renames need no space), else none is: a full disk or
  a failure leaves `out` holding the earlier set whole, never half of each."""
  import shutil
  import tempfile
  out = Path(out)
  stage = Path(tempfile.mkdtemp(prefix=".results.", dir=out))
  try:
    yield stage
    for f in sorted(stage.iterdir()):
      os.replace(f, out / f.name)
  except OSError as e:  # Named as the file it was to become, not as its staging copy.
    if e.filename and Path(e.filename).parent == stage:
      raise OSError(e.errno, e.strerror, str(out / Path(e.filename).name)) from None
    raise
  finally:
    shutil.rmtree(stage, ignore_errors=True)


def write_atomic(path: Path, text: str) -> None:
  """`text` into `path` through `atomic`."""
  with atomic(path) as tmp:
    tmp.write_text(text)


def append_whole(path: Path, text: str) -> None:
  """`text` after what `path` holds, the whole file rewritten through `atomic`: a refused write
  leaves `path` as it was, not with a cut last row as an append in place would. Appenders take
  turns (a lock on the file itself), so two benchmarks ending at once both keep their tables.
  A symlink is followed: its target grows and the link stays; the mode is kept. For files of
  Markdown tables (RESULTS.md, ~100 kB), where the copy costs nothing beside the measurement."""
  import fcntl
  path = Path(path).resolve()
  while True:
    existed = path.exists()
    fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    try:
      fcntl.flock(fd, fcntl.LOCK_EX)
      try:
        current = os.stat(path).st_ino == os.fstat(fd).st_ino
      except FileNotFoundError:
        current = False
      if not current:  # Another appender renamed its version in while this one waited.
        continue
      with open(fd, encoding="utf-8", closefd=False) as f:
        old = f.read()
      try:
        with atomic(path) as tmp:
          tmp.write_text(old + text, encoding="utf-8")
          os.chmod(tmp, os.fstat(fd).st_mode & 0o7777)  # The file keeps its permissions.
      except OSError:
        if not existed and not old:  # Leave no empty file where there was none.
          path.unlink(missing_ok=True)
        raise
      return
    finally:
      os.close(fd)


MARKER = ".mjx_flipper_out"  # Names the command that made an output dir: it may write there again.


def _refuse(message: str):
  raise errors.InputError(message)


def check_claimable(out: Path, command: str) -> Path:
  """Refuses `out` (`errors.InputError`) where `claim` would, touching nothing: a command
  checks its --out before the work and claims it after its other inputs passed. Returns the
  directory a symlink at `out` names."""
  if Path(out).is_symlink() and not Path(out).exists():
    _refuse(f"--out {out} is a link to nothing; name a directory")
  target = Path(out).resolve()
  if target.exists() and not target.is_dir():
    _refuse(f"--out {out} exists and is not a directory")
  if target.is_dir():
    names = {p.name for p in target.iterdir()}
    if names:
      owner = (target / MARKER).read_text().strip() if MARKER in names else None
      if owner != command:
        what = f"{owner}'s output" if owner else "files this command did not write"
        _refuse(f"--out {out} holds {what}; choose a new or empty directory")
  return target


def claim(out: Path, command: str) -> Path:
  """Makes `out` this command's output dir, or refuses it (`errors.InputError`) before any
  work.

  A new or empty dir becomes ours (marked with MARKER); one we made before (its MARKER names
  this command) is ours again, so a script can resume or extend its results; anything else,
  a user's files or another command's, is refused and left as it is. A symlink is followed.
  """
  out = Path(out)
  target = check_claimable(out, command)
  try:
    target.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    _refuse(f"--out {out}: cannot write there ({e.strerror})")
  # Held until the process ends: two runs of a command into one --out would lose one's
  # results (train and eval take the same lock).
  if target not in _CLAIMED:  # This process may claim it again (a script calling twice).
    _CLAIMED[target] = lock(target, command.rsplit("/", 1)[-1])
  try:
    marker = target / MARKER
    if not (marker.is_file() and marker.read_text() == command + "\n"):  # No needless write.
      marker.write_text(command + "\n")
  except OSError as e:
    _refuse(f"--out {out}: cannot write there ({e.strerror})")
  return out


_CLAIMED: dict[Path, int] = {}


def creatable(path: Path) -> Path | None:
  """The nearest existing ancestor of `path` if it is a writable directory (so `path` can be
  created under it), else None."""
  parent = Path(path).absolute().parent
  while not parent.exists():
    parent = parent.parent
  return parent if parent.is_dir() and os.access(parent, os.W_OK) else None


def check_appendable(path: Path | None, flag: str = "--results") -> None:
  """`errors.InputError` unless `path` (a file a script appends to at the end) can be
  written: checked before the measurement, so a bad path does not cost it."""
  if path is None:
    return
  path = Path(path)
  if path.exists() and not path.is_file():
    _refuse(f"{flag} {path} is not a regular file")
  # `append_whole` writes beside the file and renames: the dir must take a new file too.
  if (path.exists() and not os.access(path, os.W_OK)) or not creatable(path.resolve()):
    _refuse(f"{flag} {path} is not writable")
