"""The MLflow pyfunc model of a registered config: it runs the aligner on the simulated card.

A model version of the registry (:mod:`tuner.tracking.registry`) is an MLflow
``python_function`` model whose only artifact is the exported config file.
:meth:`AlignerModel.predict` takes a frame with a ``scenario_id`` column (and an
optional ``seed`` column, default 0), runs the config's aligner on each scenario
of the suite, under the config's regime and recorded physics, without meter
noise (as ``aligntune align`` does by default), and returns one row per scenario
with :data:`OUTPUT_COLUMNS`. So ``mlflow.pyfunc.load_model`` and the ``mlflow
models predict`` / ``serve`` tools work on a registered version.

The module imports nothing heavy at import time: unpickling the model imports
this module only, and the aligner's own modules load when the context is loaded
(torch only for the BO aligners).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import mlflow.pyfunc
import pandas as pd  # loaded by mlflow.pyfunc anyway; MLflow reads predict's type hints

if TYPE_CHECKING:
    from mlflow.models import ModelSignature

#: Artifact key (and file name) of the config inside the model.
CONFIG_ARTIFACT = "config"
CONFIG_FILE = "config.yaml"
#: Optional predict parameter: a folder of scan CSVs whose windows the scenario ids name.
SCANS_DIR_PARAM = "scans_dir"
#: Columns of :meth:`AlignerModel.predict`'s frame (names as in ``aligntune align``'s JSON).
OUTPUT_COLUMNS = (
    "scenario_id", "seed", "regime", "final_x", "final_y", "final_power_w",
    "measured_power_w", "steps", "time_s", "success", "verdict", "error",
)
_TYPES = {"scenario_id": "string", "seed": "long", "regime": "string", "final_x": "double",
          "final_y": "double", "final_power_w": "double", "measured_power_w": "double",
          "steps": "long", "time_s": "double", "success": "boolean", "verdict": "string",
          "error": "string"}


class AlignerModel(mlflow.pyfunc.PythonModel):
    """Runs an exported aligner config on simulated scenarios (one row per scenario id)."""

    def load_context(self, context: Any) -> None:
        """Read the config artifact; build the aligner, its regime and its physics."""
        from algorithms.config import read_config
        from tuner.eval.regimes import config_regime
        from tuner.sim.physics import PhysicsConfig

        config = read_config(context.artifacts[CONFIG_ARTIFACT])
        self._aligner = config.make_aligner()
        self._regime = config_regime(config.regime or "HS-H", config.provenance)
        physics = config.provenance.get("physics")
        physics = PhysicsConfig.model_validate(physics) if isinstance(physics, dict) else None
        self._physics = None if physics is None or physics.is_ideal else physics

    def predict(self, context: Any, model_input: pd.DataFrame,
                params: dict[str, Any] | None = None) -> pd.DataFrame:
        """Run the aligner once per row of ``model_input`` (``scenario_id``, optional ``seed``).

        Raises:
            UnknownScenarioError: a scenario id that is not in the suite.
            ValueError: no ``scenario_id`` column.
        """
        from tuner.errors import UnknownScenarioError
        from tuner.eval.runs import EvaluationSettings, run_one
        from tuner.sim.scenarios import build_suite

        frame = pd.DataFrame(model_input)
        if "scenario_id" not in frame.columns:
            raise ValueError(f"model input has columns {list(frame.columns)}; expected a "
                             "scenario_id column (and optionally seed)")
        suite = {s.scenario_id: s for s in build_suite((params or {}).get(SCANS_DIR_PARAM) or None)}
        settings = EvaluationSettings(regimes=(self._regime.name,), physics=self._physics)
        seeds = frame["seed"] if "seed" in frame.columns else [0] * len(frame)
        rows = []
        for scenario_id, seed in zip(frame["scenario_id"].astype(str), seeds):
            if scenario_id not in suite:
                raise UnknownScenarioError(
                    f"scenario_id {scenario_id!r} is not in the suite; expected e.g. "
                    f"{', '.join(sorted(suite)[:3])}")
            row = run_one(self._aligner, suite[scenario_id], int(seed), settings,
                          [self._regime]).rows[0]
            rows.append({key: row.get(key) for key in OUTPUT_COLUMNS} | {"seed": int(seed)})
        out = pd.DataFrame(rows, columns=list(OUTPUT_COLUMNS))
        out["error"] = out["error"].fillna("").astype(str)
        return out


def signature() -> ModelSignature:
    """In: ``scenario_id`` (optional ``seed``); out: :data:`OUTPUT_COLUMNS`; param ``scans_dir``."""
    from mlflow.models import ModelSignature
    from mlflow.types.schema import ColSpec, ParamSchema, ParamSpec, Schema

    inputs = Schema([ColSpec("string", "scenario_id"), ColSpec("long", "seed", required=False)])
    outputs = Schema([ColSpec(_TYPES[name], name) for name in OUTPUT_COLUMNS])
    params = ParamSchema([ParamSpec(SCANS_DIR_PARAM, "string", "")])
    return ModelSignature(inputs=inputs, outputs=outputs, params=params)
