"""One home per stage: the stage folders import only the stages before them, no import loops,
terrains stand alone, nothing imports the train CLI."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mjx_flipper", "terrains")


def _imports() -> dict[str, set[str]]:
  """module -> the project modules it imports anywhere in its file (lazy imports too)."""
  graph = {}
  for pkg in PACKAGES:
    for path in (ROOT / pkg).rglob("*.py"):
      mod = ".".join(path.relative_to(ROOT).with_suffix("").parts)
      deps = set()
      for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
          base = node.module
          for alias in node.names:
            sub = f"{base}.{alias.name}"
            deps.add(sub if (ROOT / (sub.replace(".", "/") + ".py")).exists() else base)
        elif isinstance(node, ast.Import):
          deps |= {a.name for a in node.names if a.name.split(".")[0] in PACKAGES}
      # A package's __init__ (the constants in mjx_flipper/__init__.py) imports nothing back.
      graph[mod] = {d for d in deps if d != mod and (ROOT / (d.replace(".", "/") + ".py")).exists()}
  return graph


# The pipeline, in order: a stage's modules import only their own stage's and earlier ones'.
# The commands (`python -m mjx_flipper.train`, `.eval`, `.drive`, `.export`, `.prebuild`) sit
# at the top of the package, after every stage.
STAGES = ("io", "core", "physics", "agents", "evaluation", "training", "envs")


def _stage(module: str) -> int:
  parts = module.split(".")
  return STAGES.index(parts[1]) if len(parts) > 1 and parts[1] in STAGES else len(STAGES)


def test_every_library_module_sits_in_a_stage_folder():
  top = sorted(p.stem for p in (ROOT / "mjx_flipper").glob("*.py") if p.stem != "__init__")
  assert top == ["drive", "eval", "export", "prebuild", "train"]
  folders = sorted(p.name for p in (ROOT / "mjx_flipper").iterdir()
                   if p.is_dir() and (p / "__init__.py").exists())
  assert folders == sorted(STAGES)


def test_no_stage_imports_a_later_one():
  later = {m: sorted(d for d in deps if d.startswith("mjx_flipper.") and _stage(d) > _stage(m))
           for m, deps in _imports().items() if m.startswith("mjx_flipper.")}
  assert {m: d for m, d in later.items() if d} == {}


def test_terrains_import_nothing_from_mjx_flipper():
  bad = {m: d for m, d in _imports().items() if m.startswith("terrains.")
         and any(x.startswith("mjx_flipper") for x in d)}
  assert not bad


def test_the_task_knows_no_backend_and_the_agent_no_task():
  graph = _imports()
  backends = {"mjx_flipper.training.train_tick", "mjx_flipper.training.mjx_backend",
              "mjx_flipper.training.cpu_backend", "mjx_flipper.envs.functional",
              "mjx_flipper.envs.gym"}
  assert graph["mjx_flipper.core.task"] & backends == set()
  assert graph["mjx_flipper.core.randomize"] & backends == set()
  assert graph["mjx_flipper.agents.tabular"] & (backends | {"mjx_flipper.core.task"}) == set()


def test_only_the_cli_itself_imports_train():
  # prebuild is a CLI that runs train's own command line (the flags a user gives it) for a tick.
  assert [m for m, d in _imports().items() if "mjx_flipper.train" in d] == ["mjx_flipper.prebuild"]
  # The experiments train through the library (`training_run`), not the CLI's argv.
  for path in (ROOT / "experiments").glob("*.py"):
    for node in ast.walk(ast.parse(path.read_text())):
      if isinstance(node, ast.ImportFrom) and node.module == "mjx_flipper":
        assert "train" not in {a.name for a in node.names}, path
      if isinstance(node, (ast.Import, ast.ImportFrom)):
        names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
        assert "mjx_flipper.train" not in names, path


def test_no_import_loops():
  graph = _imports()
  seen, stack, loops = set(), [], []

  def visit(m):
    if m in stack:
      loops.append(stack[stack.index(m):] + [m])
      return
    if m in seen:
      return
    seen.add(m)
    stack.append(m)
    for d in sorted(graph.get(m, ())):
      visit(d)
    stack.pop()

  for m in sorted(graph):
    visit(m)
  assert loops == []


def test_no_module_shadows_a_builtin():
  import builtins
  names = {p.stem for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
  # `mjx_flipper.eval` is the evaluation library and its CLI (`python -m mjx_flipper.eval`):
  # it is only ever imported under another name, so no module loses the builtin `eval`.
  assert names & set(dir(builtins)) <= {"eval"}
  import re
  for path in [*ROOT.glob("*/*.py"), *ROOT.glob("*/*/*.py"), *ROOT.glob("*/*/*/*.py")]:
    text = path.read_text()
    assert not re.search(r"import eval\s*$|import eval\s*,|import eval\s*#", text, re.M), path


def test_envs_and_benchmarks_use_no_private_backend_name():
  """The functional env and the benchmarks drive the MJX backend through its public methods
  (`geom_pos`, `fresh_data`, `ctrl`, `physics`), not its internals."""
  import re
  for path in [ROOT / "mjx_flipper" / "envs" / "functional.py",
               *(ROOT / "benchmarks").glob("*.py")]:
    text = path.read_text()
    assert not re.findall(r"(?:physics|backend)\._[a-z]\w*\(", text), path.name


def test_the_task_imports_no_agent_and_only_agents_name_the_table_agent():
  """An agent is a plug-in: the task imports none, and outside `agents/` no library module
  names the table agent or reaches into its state (`agents` registers it; the rest goes
  through the protocol)."""
  import re
  graph = _imports()
  assert not {d for d in graph["mjx_flipper.core.task"] if d.startswith("mjx_flipper.agents")}
  for path in (ROOT / "mjx_flipper").rglob("*.py"):
    if "agents" in path.relative_to(ROOT).parts:
      continue
    text = path.read_text()
    found = re.findall(r"\btabular\.\w+|import tabular|QConfig|\.agent\.q\b", text)
    assert not found, (path.name, found)


def test_no_tracked_file_names_a_development_session_or_an_issue_number():
  """The product speaks of the product: no development history (the work's sittings, its
  tracker's numbers) in code, docs or results; an upstream bug is cited as owner/repo#N."""
  import re
  import subprocess
  try:
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
  except (OSError, subprocess.CalledProcessError):  # Not a clone: every text file here.
    files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()
             and ".git" not in p.parts]
  words = re.compile(r"\bsessions?\b|\bissues? ?#?\d+", re.IGNORECASE)
  found = []
  for name in files:
    path = ROOT / name
    if path.suffix not in (".py", ".md", ".sh", ".toml", ".txt", ".csv", ".json", ".tsv") \
        or path == Path(__file__) or not path.is_file():
      continue
    text = path.read_text(errors="replace")
    found += [f"{name}: {m.group(0)}" for m in words.finditer(text)]
  assert not found, found[:5]


def test_the_readme_stays_short():
  assert len((ROOT / "README.md").read_text().splitlines()) < 250


def test_the_readmes_links_to_docs_exist():
  import re
  text = (ROOT / "README.md").read_text()
  links = re.findall(r"\]\((docs/[^)#]+)", text)
  assert links and all((ROOT / link).is_file() for link in links), links


def test_importing_the_library_starts_no_jax_backend():
  """A multi-host `train` calls `jax.distributed.initialize` after its imports, which JAX
  refuses once a backend is up: no module may compute with JAX when imported."""
  import subprocess
  import sys
  modules = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
                   for p in (ROOT / "mjx_flipper").rglob("*.py"))
  code = ("import importlib, sys\nfor m in sys.argv[1:]:\n  importlib.import_module(m)\n"
          "from jax._src import xla_bridge\nprint(sorted(xla_bridge._backends))")
  res = subprocess.run([sys.executable, "-c", code, *modules], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
  assert res.returncode == 0, res.stderr[-1500:]
  assert res.stdout.strip().splitlines()[-1] == "[]", res.stdout


# The suite by layer: unit tests run no physics (fast, no MuJoCo), physics tests step the robot
# (C MuJoCo, MJX, their parity, sharded worlds), integration tests run whole commands and runs.
TEST_LAYERS = ("unit", "physics", "integration")


def test_tests_sit_by_layer_and_unit_tests_step_no_physics():
  tests = ROOT / "tests"
  loose = sorted(p.name for p in tests.glob("test_*.py"))
  assert loose == [], f"put these in one of tests/{{{','.join(TEST_LAYERS)}}}/: {loose}"
  assert {p.parent.name for p in tests.rglob("test_*.py")} <= set(TEST_LAYERS)
  physics = {"mujoco", "mjx_flipper.physics", "mjx_flipper.training.cpu_backend",
             "mjx_flipper.training.mjx_backend", "mjx_flipper.training.training_run"}
  stepping = {}
  for path in (tests / "unit").glob("test_*.py"):
    for node in ast.walk(ast.parse(path.read_text())):
      names = ([node.module or ""] if isinstance(node, ast.ImportFrom) else
               [a.name for a in node.names] if isinstance(node, ast.Import) else [])
      names += [f"{node.module}.{a.name}" for a in getattr(node, "names", [])
                if isinstance(node, ast.ImportFrom) and node.module]
      hits = [n for n in names if any(n == p or n.startswith(p + ".") for p in physics)]
      if hits:
        stepping.setdefault(path.name, []).extend(hits)
  assert stepping == {}, stepping
