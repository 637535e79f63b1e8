"""Exported configs as versions of MLflow registered models, and the ``champion`` alias.

``aligntune export --register`` calls :func:`register_config` on the file it has
just written: the config, its gate report and its provenance become a new
version of the registered model ``aligntune-<aligner>-<regime>``
(:func:`registered_name`), an MLflow ``python_function`` model
(:class:`tuner.tracking.pyfunc_model.AlignerModel`) logged under
``registered_model/<sha>`` on the trial's MLflow run and linked to it. Every
tag value goes through :func:`~tuner.tracking.uris.mask_uri`.

The alias ``champion`` moves to the new version only when its gate is better
(:func:`champion_decision`): with no champion yet, the gate's verdict must be
``better`` (the paired interval of tuned minus paper default wholly below zero:
it beats the paper default); with a champion, the new verdict must be ``better``
too, its gate must have run on the same scans, seeds, noise, physics, regime and
failure cost (:data:`~tuner.tracking.tags.GATE_BASIS`), and its mean paired
difference to the paper default (``difference_s_per_die``) must be lower than
the champion's by more than :data:`MIN_GAIN_FRACTION` of the paper default's
expected seconds per die (a tie, or measured-compute jitter, keeps the
champion). Both differences are measured against the same paper default runs,
so the comparison is of the two configs on the same dies; it is a point
estimate (no interval between two tuned configs). Otherwise the champion stays,
and the version's ``aligntune.champion_decision`` tag says why.

:func:`fetch_config` reads the config file of a version back byte for byte
(``NAME@ALIAS``, ``NAME@VERSION``, ``models:/NAME/VERSION``, ``models:/NAME@ALIAS``);
:func:`champions` lists which version holds ``champion`` per registered model.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from tuner.errors import RegistryError
from tuner.tracking import tags as T
from tuner.tracking.pyfunc_model import CONFIG_ARTIFACT, CONFIG_FILE
from tuner.tracking.uris import mask_uri

if TYPE_CHECKING:
    import pandas as pd
    from mlflow import MlflowClient

PREFIX = "aligntune-"
CHAMPION = "champion"
#: Run artifact folder of the registered models (one subfolder per config hash).
MODEL_ARTIFACT_DIR = "registered_model"
GATE_REPORT_FILE = "gate.json"
GATE_TABLE_FILE = "gate.md"
PROVENANCE_FILE = "provenance.json"
#: Least gain over the champion that moves the alias, as a fraction of the paper
#: default's expected s/die (0.5 %: below it two configs are taken as tied).
MIN_GAIN_FRACTION = 0.005
#: Order of the gate's verdicts, best first (``none``: no gate ran).
VERDICT_RANK = ("better", "no_evidence", "worse", "none")
_PROGRESS_BAR = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_REF = re.compile(r"^(?:models:/)?(?P<name>[^/@]+)(?:@(?P<at>[^/@]+)|/(?P<version>[^/@]+))$")
_BASIS_KEYS = ("seeds", "noise", "physics", "compute", "failure_cost_s", "escape_cost_s",
               "regime_constants", "regime_file")
CHAMPION_COLUMNS = ["registered_model", "champion", "gate_verdict",
                    "gate_difference_s_per_die", "study", "trial", "run_id", "versions"]


def registered_name(algorithm: str, regime: str | None) -> str:
    """``aligntune-<algorithm>-<regime>``, other characters than ``[A-Za-z0-9._-]`` as ``_``."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", f"{algorithm}-{regime or 'no_regime'}")
    return PREFIX + safe.strip("_")


@dataclass(frozen=True)
class ModelRef:
    """A registered model's version named by number or by alias."""

    name: str
    version: str | None = None
    alias: str | None = None

    def __str__(self) -> str:
        return f"{self.name}/{self.version}" if self.version else f"{self.name}@{self.alias}"


def parse_ref(text: str) -> ModelRef:
    """``NAME@ALIAS``, ``NAME@VERSION``, ``models:/NAME/VERSION`` or ``models:/NAME@ALIAS``.

    Raises:
        RegistryError: any other form, or a name or alias with characters MLflow refuses.
    """
    expected = ("expected NAME@champion, NAME@<version>, models:/NAME/<version> or "
                "models:/NAME@<alias> (e.g. aligntune-fix_grad-HS-H@champion)")
    match = _REF.match(text.strip())
    if not match or (match["version"] and not text.startswith("models:/")):
        raise RegistryError(f"--from-registry {text!r}: {expected}")
    name, at, version = match["name"], match["at"], match["version"]
    if not _NAME.match(name) or (at and not _NAME.match(at)):
        raise RegistryError(f"--from-registry {text!r}: names and aliases hold only letters, "
                            f"digits, '.', '_' and '-'; {expected}")
    if version is not None and not version.isdigit():
        raise RegistryError(f"--from-registry {text!r}: version {version!r} is not a number; "
                            f"{expected}")
    if at is not None and at.isdigit():
        return ModelRef(name, version=at)
    return ModelRef(name, version=version, alias=at)


@dataclass(frozen=True)
class GateSummary:
    """The figures of an export gate that rank registered versions."""

    verdict: str
    difference_s_per_die: float | None
    basis: str
    default_s_per_die: float | None = None

    @classmethod
    def from_provenance(cls, record: dict[str, Any]) -> GateSummary:
        """From a config's provenance (its ``gate`` and the settings it ran under)."""
        gate = record.get("gate") if isinstance(record.get("gate"), dict) else None
        if gate is None:
            return cls("none", None, "")
        basis = {k: gate.get(k) for k in ("source", "datasets", "n_scenarios", "failure_cost_s")}
        basis.update({k: record.get(k) for k in _BASIS_KEYS})
        digest = hashlib.sha256(json.dumps(basis, sort_keys=True, default=str).encode())
        default = gate.get("paper_default") if isinstance(gate.get("paper_default"), dict) else {}
        return cls(str(gate.get("verdict", "none")), _number(gate.get("difference_s_per_die")),
                   digest.hexdigest()[:16], _number(default.get("expected_s_per_die")))

    @classmethod
    def from_tags(cls, tags: dict[str, str]) -> GateSummary:
        """From a registered version's tags (``none`` when they are missing)."""
        return cls(tags.get(T.GATE_VERDICT, "none"), _number(tags.get(T.GATE_DIFFERENCE)),
                   tags.get(T.GATE_BASIS, ""), _number(tags.get(T.GATE_DEFAULT)))


def _number(value: Any) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def champion_decision(new: GateSummary, champion: tuple[str, GateSummary] | None
                      ) -> tuple[bool, str]:
    """Whether ``champion`` moves to the new version, and why (see the module docstring).

    Args:
        new: the new version's gate.
        champion: the current champion's version and gate (None: the paper default holds it).
    """
    if champion is None:
        if new.verdict == "better":
            return True, "gate verdict better: beats the paper default (no champion before)"
        return False, (f"gate verdict {new.verdict}: not shown better than the paper default; "
                       "no champion")
    version, held = champion
    stays = f"champion stays on version {version}"
    if new.verdict != "better":
        return False, f"gate verdict {new.verdict} (champion's: {held.verdict}); {stays}"
    if held.verdict != "better" or held.difference_s_per_die is None:
        return True, f"gate verdict better; the champion (version {version}) had {held.verdict}"
    if new.basis != held.basis or new.difference_s_per_die is None:
        return False, (f"gated on other scans or settings than version {version}, so the two "
                       f"cannot be ranked; {stays}")
    margin = MIN_GAIN_FRACTION * abs(new.default_s_per_die or held.default_s_per_die or 0.0)
    figures = (f"tuned - paper default {new.difference_s_per_die:+.4f} s/die vs version "
               f"{version}'s {held.difference_s_per_die:+.4f}")
    if new.difference_s_per_die < held.difference_s_per_die - margin:
        return True, f"gate verdict better and {figures}"
    return False, (f"{figures}: not lower by more than {margin:.4f} s/die "
                   f"({100 * MIN_GAIN_FRACTION:g} % of the paper default's); {stays}")


@dataclass
class Registration:
    """What :func:`register_config` did."""

    name: str
    version: str
    run_id: str
    champion: bool
    decision: str

    def summary(self) -> str:
        """Two lines for the terminal."""
        alias = f"; alias {CHAMPION} -> version {self.version}" if self.champion else ""
        return (f"registered {self.name} version {self.version} (run {self.run_id}){alias}\n"
                f"  champion: {self.decision}")


def version_tags(record: dict[str, Any], config_sha: str) -> dict[str, str]:
    """The registered version's tags: study, trial, gate figures, versions (all masked)."""
    gate = record.get("gate") if isinstance(record.get("gate"), dict) else {}
    summary = GateSummary.from_provenance(record)
    tags = {
        T.STUDY: record.get("study"), T.TRIAL: record.get("trial"),
        T.STORAGE: record.get("storage"), T.VERSION: record.get("aligntune_version"),
        T.GIT_COMMIT: record.get("git_commit"), T.CONFIG_SHA256: config_sha,
        T.GATE_VERDICT: summary.verdict, T.GATE_BASIS: summary.basis,
        T.GATE_DIFFERENCE: gate.get("difference_s_per_die"),
        T.GATE_DIFFERENCE_LOW: gate.get("difference_ci95_low"),
        T.GATE_DIFFERENCE_HIGH: gate.get("difference_ci95_high"),
        T.GATE_TUNED: (gate.get("tuned") or {}).get("expected_s_per_die"),
        T.GATE_DEFAULT: (gate.get("paper_default") or {}).get("expected_s_per_die"),
    }
    return {key: mask_uri(str(value)) for key, value in tags.items() if value is not None}


def _pip_requirements() -> list[str]:
    import mlflow

    from tuner.tracking.provenance import provenance

    version = provenance().get(T.VERSION, "unknown")
    pins = [f"mlflow=={mlflow.__version__}"]
    return pins + (["aligntune"] if version == "unknown" else [f"aligntune=={version}"])


def _save_model(folder: Path, config_bytes: bytes, record: dict[str, Any],
                gate_table: str | None) -> Path:
    """The pyfunc model folder: the config byte for byte, the gate report, the provenance."""
    import mlflow.pyfunc

    from tuner.tracking.pyfunc_model import AlignerModel, signature

    files = {CONFIG_ARTIFACT: (CONFIG_FILE, config_bytes),
             "gate_report": (GATE_REPORT_FILE, _json(record.get("gate"))),
             "provenance": (PROVENANCE_FILE, _json(record))}
    if gate_table:
        files["gate_table"] = (GATE_TABLE_FILE, (gate_table + "\n").encode())
    staged = folder / "staged"
    staged.mkdir()
    artifacts = {}
    for key, (name, content) in files.items():
        (staged / name).write_bytes(content)
        artifacts[key] = str(staged / name)
    model_dir = folder / "model"
    with _quiet_mlflow():  # its advice on cloudpickle, type hints and input examples
        mlflow.pyfunc.save_model(
            path=str(model_dir), python_model=AlignerModel(), artifacts=artifacts,
            signature=signature(), pip_requirements=_pip_requirements(),
            metadata={"aligntune_study": str(record.get("study")),
                      "aligntune_trial": str(record.get("trial"))})
    return model_dir


@contextlib.contextmanager
def _quiet_mlflow() -> Iterator[None]:
    """MLflow's warnings and INFO logs off (its download progress bar too) for the block."""
    logger = logging.getLogger("mlflow")
    level = logger.level
    logger.setLevel(logging.ERROR)
    bar = os.environ.get(_PROGRESS_BAR)
    os.environ[_PROGRESS_BAR] = "false"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)
        if bar is None:
            os.environ.pop(_PROGRESS_BAR, None)
        else:
            os.environ[_PROGRESS_BAR] = bar


def _json(value: Any) -> bytes:
    return (mask_uri(json.dumps(value, indent=2, sort_keys=True, default=str)) + "\n").encode()


def _ensure_model(client: MlflowClient, name: str, algorithm: str, regime: str | None) -> None:
    from mlflow.exceptions import MlflowException

    try:
        client.get_registered_model(name)
    except MlflowException as exc:
        if exc.error_code != "RESOURCE_DOES_NOT_EXIST":
            raise
        client.create_registered_model(
            name, tags={T.ALGORITHM: algorithm, T.REGIME: str(regime)},
            description=(f"aligntune configs of {algorithm} tuned for {regime}; alias "
                         f"{CHAMPION}: the version with the best export gate"))


def current_champion(client: MlflowClient, name: str) -> tuple[str, GateSummary] | None:
    """The version holding ``champion`` and its gate (None when no version holds it)."""
    from mlflow.exceptions import MlflowException

    try:
        held = client.get_model_version_by_alias(name, CHAMPION)
    except MlflowException as exc:
        if exc.error_code in ("RESOURCE_DOES_NOT_EXIST", "INVALID_PARAMETER_VALUE"):
            return None
        raise
    return str(held.version), GateSummary.from_tags(held.tags)


def register_config(config_path: Path, run_id: str | None, tracking_uri: str,
                    gate_table: str | None = None) -> Registration:
    """Register an exported config as a new version and move ``champion`` when it is better.

    Args:
        config_path: the file ``aligntune export`` wrote (stored byte for byte).
        run_id: the trial's MLflow run (holds the model's files; the version links to it).
        tracking_uri: the store of the run and of the registry.
        gate_table: the gate's markdown table, stored beside the gate's figures.

    Raises:
        RegistryError: no run to link to, or a config without algorithm.
        TrackingError: the store is unreachable or fails.
    """
    from tuner.tracking.tracker import open_client, tracking_errors

    if not run_id:
        raise RegistryError(f"{config_path} was exported, but not registered: its trial has no "
                            "MLflow run (tuned with tracking off); expected a tracked trial")
    config_bytes = Path(config_path).read_bytes()
    document = yaml.safe_load(config_bytes)
    record = document.get("provenance") or {}
    algorithm, regime = document.get("algorithm"), document.get("regime")
    if not algorithm:
        raise RegistryError(f"{config_path} names no algorithm; expected an exported config")
    name, sha = registered_name(algorithm, regime), hashlib.sha256(config_bytes).hexdigest()
    client = open_client(tracking_uri)
    with tracking_errors(tracking_uri):
        _ensure_model(client, name, algorithm, regime)
        with tempfile.TemporaryDirectory(prefix="aligntune-register-") as tmp:
            model_dir = _save_model(Path(tmp), config_bytes, record, gate_table)
            client.log_artifacts(run_id, str(model_dir), f"{MODEL_ARTIFACT_DIR}/{sha[:12]}")
        version = client.create_model_version(
            name, source=f"runs:/{run_id}/{MODEL_ARTIFACT_DIR}/{sha[:12]}", run_id=run_id,
            tags=version_tags(record, sha),
            description=mask_uri(f"{record.get('study')} trial {record.get('trial')}: "
                                 f"{(record.get('gate') or {}).get('verdict', 'no gate')}"))
        move, why = champion_decision(GateSummary.from_provenance(record),
                                      current_champion(client, name))
        if move:
            client.set_registered_model_alias(name, CHAMPION, version.version)
        client.set_model_version_tag(name, version.version, T.CHAMPION_DECISION, why)
    return Registration(name, str(version.version), run_id, move, why)


def _resolve(client: MlflowClient, ref: ModelRef, uri: str) -> Any:
    """The model version ``ref`` names; one-line errors for a missing model, version or alias."""
    from mlflow.exceptions import MlflowException

    try:
        model = client.get_registered_model(ref.name)
    except MlflowException as exc:
        if exc.error_code != "RESOURCE_DOES_NOT_EXIST":
            raise
        known = sorted(m.name for m in client.search_registered_models(max_results=100))
        raise RegistryError(f"no registered model {ref.name!r} in {mask_uri(uri)}; registered "
                            f"models there: {', '.join(known) or 'none'}") from None
    versions = sorted(int(v.version) for v in client.search_model_versions(
        f"name = '{ref.name}'", max_results=1000))
    if ref.alias is not None:
        aliases = getattr(model, "aliases", {}) or {}
        if ref.alias not in aliases:
            listed = ", ".join(f"{a} -> {v}" for a, v in sorted(aliases.items())) or "none"
            raise RegistryError(f"registered model {ref.name!r} has no alias {ref.alias!r} "
                                f"(aliases: {listed}; versions: {_span(versions)})")
        return client.get_model_version_by_alias(ref.name, ref.alias)
    if int(ref.version or 0) not in versions:
        raise RegistryError(f"registered model {ref.name!r} has no version {ref.version} "
                            f"(versions: {_span(versions)})")
    return client.get_model_version(ref.name, str(ref.version))


def _span(versions: list[int]) -> str:
    return ", ".join(map(str, versions)) if versions else "none"


def fetch_config(ref: ModelRef, tracking_uri: str) -> tuple[bytes, Any]:
    """The config file of the version ``ref`` names, byte for byte, and the version.

    Raises:
        RegistryError: no such model, version or alias, or a version without a config.
        TrackingError: the store is unreachable or fails.
    """
    import mlflow.artifacts

    from tuner.tracking.tracker import open_client, tracking_errors

    client = open_client(tracking_uri)
    with tracking_errors(tracking_uri):
        version = _resolve(client, ref, tracking_uri)
        root = client.get_model_version_download_uri(ref.name, version.version)
        with tempfile.TemporaryDirectory(prefix="aligntune-fetch-") as tmp:
            try:
                with _quiet_mlflow():
                    local = mlflow.artifacts.download_artifacts(
                        artifact_uri=f"{root.rstrip('/')}/artifacts/{CONFIG_FILE}",
                        dst_path=tmp, tracking_uri=tracking_uri)
            except OSError:
                raise RegistryError(f"{ref} (version {version.version}) holds no {CONFIG_FILE}; "
                                    "expected a version registered by aligntune export "
                                    "--register") from None
            return Path(local).read_bytes(), version


def champions(tracking_uri: str) -> pd.DataFrame:
    """Per registered model ``aligntune-*``: the version holding ``champion``, its gate, lineage.

    Returns:
        Frame with :data:`CHAMPION_COLUMNS` (``champion`` empty when no version holds it).
    """
    import pandas as pd

    from tuner.tracking.tracker import open_client, tracking_errors

    client = open_client(tracking_uri)
    rows = []
    with tracking_errors(tracking_uri):
        models = client.search_registered_models(filter_string=f"name LIKE '{PREFIX}%'",
                                                 max_results=1000)
        for model in sorted(models, key=lambda m: m.name):
            versions = client.search_model_versions(f"name = '{model.name}'", max_results=1000)
            held = (getattr(model, "aliases", {}) or {}).get(CHAMPION)
            tags = next((v.tags for v in versions if str(v.version) == str(held)), {})
            run = next((v.run_id for v in versions if str(v.version) == str(held)), "")
            rows.append({"registered_model": model.name, "champion": str(held or ""),
                         "gate_verdict": tags.get(T.GATE_VERDICT, ""),
                         "gate_difference_s_per_die": _number(tags.get(T.GATE_DIFFERENCE)),
                         "study": tags.get(T.STUDY, ""), "trial": tags.get(T.TRIAL, ""),
                         "run_id": run or "", "versions": len(versions)})
    return pd.DataFrame(rows, columns=CHAMPION_COLUMNS)
