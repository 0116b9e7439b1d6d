"""The dependency rules of DESIGN.md: the core imports no hardware, simulator or audio-device
library at module level; robot never imports sim or mujoco."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys

import pytest

import nsa
import robot

FORBIDDEN_IN_CORE = ("robot", "sim", "mujoco", "dynamixel_sdk", "sounddevice", "serial")
FORBIDDEN_IN_ROBOT = ("sim", "mujoco")


def _modules(pkg) -> list[str]:
    return [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]


# What a module imports at module level, each in a process of its own: a child forked from one
# server interpreter (136 modules; a fresh interpreter each spent ~0.4 s of CPU starting Python and
# re-importing numpy and scipy, most of this file's time). The server has imported the standard
# library and the allowed third-party libraries below and nothing of nsa, robot or sim, and it checks
# that no forbidden name is among what it has loaded; so a forbidden module in a child's sys.modules
# was imported by the module under test, as in a fresh interpreter.
PRELOADED = ("numpy", "scipy.signal", "scipy.stats", "scipy.linalg", "scipy.interpolate", "scipy.optimize",
             "scipy.spatial", "sklearn.linear_model", "sklearn.covariance", "hmmlearn.hmm", "soundfile", "joblib")
_SERVER = """
import importlib, json, os, sys, traceback
for name in sys.argv[2].split(","):
    importlib.import_module(name)
ours = sorted({m.split(".")[0] for m in sys.modules} & set(sys.argv[1].split(",") + ["nsa", "robot", "sim"]))
print(json.dumps({"server": ours}), flush=True)
for line in sys.stdin:
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            importlib.import_module(line.strip())
            doc = {"modules": sorted(sys.modules)}
        except BaseException:
            doc = {"error": traceback.format_exc()}
        with os.fdopen(w, "w") as f:
            f.write(json.dumps(doc))
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        doc = f.read()
    os.waitpid(pid, 0)
    print(doc or json.dumps({"error": "the child died"}), flush=True)
"""


def _loaded_after_import(module: str) -> set[str]:
    """The top-level names in sys.modules after importing ``module`` in a fresh interpreter: for a
    one-off check from another test file (tests/nsa/live/test_vmc_stream.py), where starting the
    server below would cost more than it saves."""
    code = f"import sys, importlib; importlib.import_module({module!r}); print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {m.split(".")[0] for m in out.stdout.split()}


@pytest.fixture(scope="module")
def loaded_after_import():
    """``f(module)``: the top-level names in sys.modules after importing ``module`` in a child
    forked from the server (an import error fails the test with the child's traceback)."""
    forbidden = sorted(set(FORBIDDEN_IN_CORE) | set(FORBIDDEN_IN_ROBOT))
    server = subprocess.Popen([sys.executable, "-c", _SERVER, ",".join(forbidden), ",".join(PRELOADED)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert server.stdin is not None and server.stdout is not None
    first = json.loads(server.stdout.readline())
    assert first["server"] == [], f"the import server itself loaded {first['server']}: the check would see them"

    def loaded(module: str) -> set[str]:
        assert server.stdin is not None and server.stdout is not None
        server.stdin.write(module + "\n")
        server.stdin.flush()
        doc = json.loads(server.stdout.readline())
        assert "error" not in doc, f"importing {module}: {doc['error']}"
        return {m.split(".")[0] for m in doc["modules"]}

    yield loaded
    server.stdin.close()
    server.wait(timeout=30)


@pytest.mark.parametrize("module", [m for m in _modules(nsa) if m != "nsa.cli"])
def test_core_imports_no_hardware(module: str, loaded_after_import) -> None:
    loaded = loaded_after_import(module)
    bad = sorted(loaded & set(FORBIDDEN_IN_CORE))
    assert not bad, f"{module} imports {bad} at module level"


@pytest.mark.parametrize("module", _modules(robot))
def test_robot_never_imports_sim(module: str, loaded_after_import) -> None:
    loaded = loaded_after_import(module)
    bad = sorted(loaded & set(FORBIDDEN_IN_ROBOT))
    assert not bad, f"{module} imports {bad}"


# -- rules over every import the source can execute (function level too), from the AST ----------
from tests.test_imports import import_graph  # noqa: E402

APP_LAYERS = ("nsa.app", "nsa.research", "nsa.live", "nsa.cli")


def _under(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _violations(sources: tuple[str, ...], targets: tuple[str, ...], exempt: tuple[str, ...] = ()
                ) -> list[str]:
    graph = import_graph()
    return sorted(f"{m} imports {t} (line {line})" for m, deps in graph.items()
                  if _under(m, sources) and not _under(m, exempt)
                  for t, line in deps.items() if _under(t, targets))


def test_core_never_imports_the_application_layers() -> None:
    """The core (nsa minus app, research, live, cli) is below all of them, even in a function."""
    bad = _violations(("nsa",), APP_LAYERS, exempt=APP_LAYERS)
    assert not bad, "\n".join(bad)


def test_research_never_imports_sim_robot_or_the_app() -> None:
    """Research evaluates the core (and live's choices) offline: no simulator, no hardware."""
    bad = _violations(("nsa.research",), ("sim", "robot", "nsa.app", "nsa.cli"))
    bad += [v for v in _third_party("nsa", ("mujoco", "dynamixel_sdk")) if v.startswith("nsa.research")]
    assert not bad, "\n".join(bad)


def test_nothing_but_the_cli_imports_it() -> None:
    bad = _violations(("nsa", "robot", "sim"), ("nsa.cli",), exempt=("nsa.cli",))
    assert not bad, "\n".join(bad)


def _third_party(package: str, names: tuple[str, ...]) -> list[str]:
    """Imports of the third-party ``names`` anywhere in ``package`` (AST, any level)."""
    import ast

    from tests.test_imports import ROOT, _imports, module_files

    out = []
    for mod, path in module_files().items():
        if mod.split(".")[0] != package:
            continue
        for name, line in _imports(ast.parse(path.read_text()), mod, path.name == "__init__.py"):
            if name.split(".")[0] in names:
                out.append(f"{mod} imports {name} ({path.relative_to(ROOT)}:{line})")
    return sorted(set(out))


def test_robot_never_imports_sim_or_mujoco_even_in_a_function() -> None:
    bad = _violations(("robot",), ("sim",)) + _third_party("robot", ("sim", "mujoco"))
    assert not bad, "\n".join(bad)


def test_the_core_never_imports_hardware_or_the_simulator() -> None:
    """The core drives hardware only through what the CLI hands it: no module of the core
    imports robot, sim or a device library at any level (module or function)."""
    core = [m for m in import_graph() if m.startswith("nsa.") and not _under(m, APP_LAYERS)]
    bad = _violations(tuple(core), ("robot", "sim"))
    bad += [v for v in _third_party("nsa", ("mujoco", "dynamixel_sdk", "sounddevice", "serial"))
            if not _under(v.split()[0], APP_LAYERS)]
    assert not bad, "\n".join(bad)
