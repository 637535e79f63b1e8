"""The registry of aligners: lazy by name, in listing order, refusing duplicates.

A controller running a gradient or fit config must never import torch: the
subprocess tests load and run exported Fix-Grad and Peak-Fit configs in a fresh
interpreter and list the heavy modules that got in.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import pytest

from algorithms.base import ALIGNER_MODULES, REGISTRY, Aligner, AlignerParams, Registry
from algorithms.config import write_config
from algorithms.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "botorch", "gpytorch", "scipy")

_RUN = r"""
import json, math, sys

import algorithms

after_import = sorted({m.split(".")[0] for m in sys.modules} & set(sys.argv[2].split(",")))


class GaussianStage:
    bounds_v = (0.0, 120.0)

    def __init__(self):
        self.position_v = (0.0, 0.0)

    def move_to(self, x_v, y_v):
        self.position_v = (x_v, y_v)

    def measure(self):
        x_v, y_v = self.position_v
        return 4e-5 * math.exp(-2.0 * ((x_v - 70.0) ** 2 + (y_v - 50.0) ** 2) / 45.0 ** 2)


aligner = algorithms.load_config(sys.argv[1])
trace = aligner.run(GaussianStage(), seed=0)
print(json.dumps({
    "algorithm": aligner.name,
    "steps": trace.steps,
    "after_import": after_import,
    "after_run": sorted({m.split(".")[0] for m in sys.modules} & set(sys.argv[2].split(","))),
}))
"""


def _run_config(config: Path, watched: tuple[str, ...]) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _RUN, str(config), ",".join(watched)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", ["fix_grad", "peak_fit"])
def test_a_gradient_or_fit_config_runs_without_torch(tmp_path: Path, name: str) -> None:
    config = write_config(tmp_path / f"{name}.yaml", name, {}, "HS-H", {"study": "test"})
    report = _run_config(config, HEAVY)
    assert report["algorithm"] == name
    assert report["steps"] > 0
    assert report["after_import"] == []
    assert "torch" not in report["after_run"]
    assert "botorch" not in report["after_run"]
    assert "gpytorch" not in report["after_run"]


def test_a_bo_config_imports_torch_when_it_is_asked_for(tmp_path: Path) -> None:
    config = write_config(tmp_path / "local_bo.yaml", "local_bo", {"max_iterations": 2}, "HS-H", {})
    report = _run_config(config, HEAVY)
    assert report["after_import"] == []
    assert {"torch", "botorch", "gpytorch"} <= set(report["after_run"])


def test_the_listing_is_the_table_in_order_and_needs_no_import() -> None:
    fresh = Registry({"b": "no.such.module", "a": "no.such.module"})
    assert list(fresh) == ["b", "a"]
    assert len(fresh) == 2
    assert "a" in fresh and "c" not in fresh
    assert list(ALIGNER_MODULES) == list(REGISTRY)[: len(ALIGNER_MODULES)]
    assert list(REGISTRY)[:7] == [
        "ref_coarse", "ref_coarse_fine", "cross", "local_bo", "global_bo", "var_grad", "fix_grad",
    ]


def test_every_table_entry_is_defined_by_its_module() -> None:
    for name, module in ALIGNER_MODULES.items():
        assert REGISTRY[name].__module__ == module
        assert REGISTRY[name].name == name


class _Params(AlignerParams):
    pass


def _aligner_class(name: str) -> type[Aligner]:
    class Dummy(Aligner):
        Params: ClassVar[type[AlignerParams]] = _Params

        def _search(self, stage, rng) -> None:
            stage.move_to(0.0, 0.0)

        def max_steps(self) -> int:
            return 1

    Dummy.name = name
    return Dummy


def test_a_second_class_under_a_name_is_refused() -> None:
    fresh = Registry()
    fresh.register(_aligner_class("dummy"))
    with pytest.raises(ValueError, match="'dummy' is already registered"):
        fresh.register(_aligner_class("dummy"))


def test_a_name_of_the_table_is_reserved_for_its_module() -> None:
    fresh = Registry({"fix_grad": "algorithms.gradient"})
    with pytest.raises(ValueError, match="'fix_grad' is reserved for algorithms.gradient"):
        fresh.register(_aligner_class("fix_grad"))


def test_a_name_beyond_the_table_is_listed_after_it() -> None:
    fresh = Registry({"first": "no.such.module"})
    extra = fresh.register(_aligner_class("extra"))
    assert list(fresh) == ["first", "extra"]
    assert fresh["extra"] is extra


def test_an_unknown_name_is_a_config_error_listing_the_names() -> None:
    with pytest.raises(ConfigError, match="unknown aligner 'nope'; expected one of ref_coarse, "):
        REGISTRY["nope"]


def test_a_module_that_cannot_be_imported_is_one_config_error() -> None:
    fresh = Registry({"ghost": "algorithms.no_such_module"})
    with pytest.raises(ConfigError, match=r"aligner 'ghost' needs algorithms.no_such_module, "
                                          r"which cannot be imported \(No module named"):
        fresh["ghost"]
