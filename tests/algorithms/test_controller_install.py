"""The controller-only install: ``pip install aligntune`` runs an exported config without the tuner.

Two checks instead of a throwaway venv per run (the machine is offline: its pip
cache is empty and only the torch wheel lies on disk, so a real venv cannot get
botorch, gpytorch, scipy ... without the network):

* the distribution metadata (``pyproject.toml``): the base requirements are
  exactly what :mod:`algorithms` imports, the tuning stack is in the ``tune`` extra;
* a subprocess in which the tuning stack cannot be imported (a meta-path finder
  refuses ``tuner``, ``optuna``, ``mlflow``, ``pandas``, ``matplotlib`` ...) loads an
  exported config with :func:`algorithms.load_config` and runs its aligner on a
  small stub :class:`~algorithms.stage.Stage`.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import tomllib

from algorithms.config import dump_config

ROOT = Path(__file__).resolve().parents[2]
#: What ``algorithms`` may import at module level: distribution name -> import name.
BASE = {
    "torch": "torch", "botorch": "botorch", "gpytorch": "gpytorch", "numpy": "numpy",
    "scipy": "scipy", "pydantic": "pydantic", "pyyaml": "yaml", "threadpoolctl": "threadpoolctl",
}
#: The tuning stack: in the ``tune`` extra, never importable on the controller.
TUNING = ("optuna", "mlflow", "pandas", "matplotlib", "tqdm", "cmaes", "sqlalchemy")


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower()


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_base_requirements_are_what_algorithms_needs_and_the_tuning_stack_is_extra() -> None:
    project = _project()
    base = {_name(r) for r in project["dependencies"]}
    assert base == set(BASE)
    assert "torch==2.13.0" in project["dependencies"]  # the CPU build on disk
    tune = {_name(r) for r in project["optional-dependencies"]["tune"]}
    assert {"optuna", "mlflow", "pandas", "matplotlib", "tqdm", "cmaes", "psycopg2-binary"} <= tune
    assert not base & tune
    assert project["scripts"] == {"aligntune": "tuner.cli.main:main"}


def test_algorithms_imports_only_the_standard_library_and_the_base_requirements() -> None:
    allowed = set(BASE.values()) | {"algorithms"} | set(sys.stdlib_module_names)
    for path in sorted((ROOT / "algorithms").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in tree.body:  # module level: lazy imports inside functions may be optional extras
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] in allowed, f"{path.relative_to(ROOT)} imports {name}"


_CONTROLLER = r'''
import importlib.abc
import sys

BLOCKED = {blocked!r}


class NoTuningStack(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (controller install)", name=name)
        return None


sys.meta_path.insert(0, NoTuningStack())

import json
import math

import algorithms

try:
    import tuner  # noqa: F401
except ModuleNotFoundError:
    tuner_missing = True
else:
    tuner_missing = False


class GaussianStage:
    """A stand-in card: power peaks at (70, 50) V, exact positions, no noise."""

    bounds_v = (0.0, 120.0)

    def __init__(self):
        self.x_v, self.y_v = 0.0, 0.0

    @property
    def position_v(self):
        return self.x_v, self.y_v

    def move_to(self, x_v, y_v):
        self.x_v, self.y_v = x_v, y_v

    def measure(self):
        return self.measure_at(self.x_v, self.y_v)

    @staticmethod
    def measure_at(x_v, y_v):
        r2 = (x_v - 70.0) ** 2 + (y_v - 50.0) ** 2
        return 4e-5 * math.exp(-2.0 * r2 / 45.0 ** 2)


aligner = algorithms.load_config({config!r})
trace = aligner.run(GaussianStage(), seed=0)
print(json.dumps({{
    "tuner_missing": tuner_missing,
    "algorithm": aligner.name,
    "steps": len(trace.powers_w),
    "final_power_w": GaussianStage().measure_at(*trace.moves_v[-1]),
    "loaded": sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED),
}}))
'''


def test_an_exported_config_runs_without_the_tuning_stack(tmp_path: Path) -> None:
    config = tmp_path / "fix_grad-HS-H.yaml"
    config.write_text(dump_config("fix_grad", {}, "HS-H", {"study": "fix_grad-HS-H", "trial": 0}))
    code = _CONTROLLER.format(blocked=(*TUNING, "tuner", "search_spaces"), config=str(config))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["tuner_missing"] is True
    assert report["algorithm"] == "fix_grad"
    assert report["loaded"] == []  # no module of the tuning stack got in
    assert report["steps"] > 0
    # A smooth single peak: Fix-Grad's paper defaults end within 95 % of its 40 uW.
    assert report["final_power_w"] >= 0.95 * 4e-5
