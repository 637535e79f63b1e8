"""The scan world on disk: ``manifest.yaml``, the tuning suite and the family-aware split.

:func:`write_world` writes :func:`tuner.sim.world.generate_world` as 31 x 31
CSVs plus ``manifest.yaml``; :func:`write_tuning_suite` adds the bundled eight
(family ``"bundled"``); :func:`split_by_family` holds out whole families. The
family samplers live in :mod:`tuner.sim.world` (which re-exports these names).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from algorithms.files import atomic_write, atomic_write_text
from algorithms.yaml_files import read_yaml
from tuner.sim.scans import Scan, bundled_scans_dir, write_scan
from tuner.sim.synthetic import BUNDLED_SPECS
from tuner.sim.world import (
    MANIFEST_NAME,
    WORLD_VERSION,
    WorldError,
    generate_world,
    resolve_families,
    spec_params,
)


def _write(out_dir: str | Path, header: dict[str, Any], rows: list[dict[str, Any]],
           scans: Sequence[Scan], copies: dict[str, bytes] | None = None) -> Path:
    """Write ``scans`` (and ``copies``: file name -> bytes), then the manifest, each atomically.

    Raises:
        WorldError: ``out_dir`` holds scan CSVs this call would not write (they
            would silently join a ``--scans DIR`` suite).
    """
    out_dir = Path(out_dir)
    copies = copies or {}
    if out_dir.exists():
        mine = {row["file"] for row in rows}
        foreign = sorted(p.name for p in out_dir.glob("*.csv") if p.name not in mine)
        if foreign:
            raise WorldError(
                f"{out_dir} already holds other scan CSVs ({', '.join(foreign[:3])}"
                f"{', ...' if len(foreign) > 3 else ''}); expected an empty or world-only folder"
            )
    for name, data in copies.items():
        atomic_write(out_dir / name, lambda handle, data=data: handle.write(data))
    for scan in scans:
        write_scan(scan, out_dir / f"{scan.name}.csv")
    manifest = {**header, "scans": rows}
    return atomic_write_text(out_dir / MANIFEST_NAME, yaml.safe_dump(manifest, sort_keys=False))


def write_world(
    out_dir: str | Path, n: int, seed: int, families: Sequence[str] | None = None
) -> Path:
    """Write :func:`generate_world` as CSVs plus ``manifest.yaml`` (all atomic).

    Returns:
        The manifest's path.

    Raises:
        WorldError: bad ``n``, ``seed`` or family, or ``out_dir`` holds other scan CSVs.
    """
    world = generate_world(n, seed, families)
    header = {"version": WORLD_VERSION, "seed": seed, "n": n,
              "families": [f.name for f in resolve_families(families)]}
    return _write(out_dir, header, [row for _, row in world], [scan for scan, _ in world])


def read_manifest(path: str | Path) -> list[dict[str, Any]]:
    """The scan rows of a ``manifest.yaml`` (or of the one inside folder ``path``)."""
    path = Path(path)
    path = path / MANIFEST_NAME if path.is_dir() else path
    data = read_yaml(path, "scan manifest", WorldError)
    if not isinstance(data, dict) or not isinstance(data.get("scans"), list):
        raise WorldError(f"{path}: expected a mapping with a 'scans' list")
    return data["scans"]


def manifest_specs(directory: str | Path) -> dict[str, Any] | None:
    """Each listed scan's :class:`~tuner.sim.world.WorldSpec`, by dataset (the CSV's stem).

    Args:
        directory: a scan folder.

    Returns:
        ``None`` when the folder has no ``manifest.yaml`` (real scans), else the
        specs rebuilt from each row's ``params``.

    Raises:
        WorldError: the manifest is unreadable, or a row lacks ``file`` or valid ``params``.
    """
    from pydantic import ValidationError

    from tuner.sim.world import WorldSpec

    path = Path(directory) / MANIFEST_NAME
    if not path.is_file():
        return None
    specs: dict[str, Any] = {}
    for number, row in enumerate(read_manifest(path), start=1):
        if not (isinstance(row, dict) and "file" in row and isinstance(row.get("params"), dict)):
            raise WorldError(f"{path}: scan {number} needs 'file' and a 'params' mapping")
        try:
            specs[Path(str(row["file"])).stem] = WorldSpec.model_validate(row["params"])
        except ValidationError as error:
            first = error.errors()[0]
            raise WorldError(
                f"{path}: scan {number} ({row['file']}): params.{'.'.join(map(str, first['loc']))}"
                f" {first['msg']}"
            ) from None
    return specs


def manifest_frame(path: str | Path) -> Any:
    """The manifest as a pandas frame, nested knobs flattened with a dot
    (``params.mfd_um``, ``params.secondary_lobe.amplitude_rel``)."""
    import pandas as pd

    return pd.json_normalize(read_manifest(path))


# ---- the tuning suite and the family-aware split

#: The default tuning suite: the bundled eight plus this many generated scans, four
#: per family. Two per family let a study fit its seed line to a handful of peak
#: positions and lose on fresh dies (``docs/generalisation.md``); an unpruned
#: Fix-Grad trial over 8 + 36 takes about 0.9 s (``bench/bench_tuning_trial.py``)...
DEFAULT_SUITE_SIZE = 36
#: ... drawn with this seed (never use it for an evaluation world).
DEFAULT_SUITE_SEED = 2026


def write_tuning_suite(
    out_dir: str | Path, n: int = DEFAULT_SUITE_SIZE, seed: int = DEFAULT_SUITE_SEED,
    families: Sequence[str] | None = None,
) -> Path:
    """Write the bundled eight (family ``"bundled"``) and a generated world into one folder.

    Returns:
        The manifest's path; the folder is a ``--scans DIR`` suite of ``9 (8 + n)`` scenarios.
    """
    world = generate_world(n, seed, families)
    copies = {f"{s.name}.csv": (bundled_scans_dir() / f"{s.name}.csv").read_bytes()
              for s in BUNDLED_SPECS}
    bundled = [{"file": f"{s.name}.csv", "dataset": s.name, "family": "bundled",
                "params": spec_params(s)} for s in BUNDLED_SPECS]
    header = {"version": WORLD_VERSION, "seed": seed, "n": n, "bundled": len(bundled),
              "families": ["bundled", *(f.name for f in resolve_families(families))]}
    rows = [*bundled, *(row for _, row in world)]
    return _write(out_dir, header, rows, [scan for scan, _ in world], copies)


@dataclass(frozen=True)
class FamilySplit:
    """Dataset names of a family-aware hold-out.

    Attributes:
        train: datasets to tune on (none of a held-out family).
        heldout: datasets held out (every scan of ``heldout_families`` and the chosen scans).
        heldout_families: the families held out whole.
    """

    train: list[str]
    heldout: list[str]
    heldout_families: list[str]


def split_by_family(
    manifest: Any,
    holdout_families: Sequence[str] = (),
    holdout_scans: int | Sequence[str] = 0,
    seed: int = 0,
) -> FamilySplit:
    """Hold out whole families, then ``holdout_scans`` more scans of the other families.

    Args:
        manifest: :func:`read_manifest` rows, a frame with ``dataset`` and
            ``family`` columns, or a manifest path or folder.
        holdout_families: families whose every scan is held out (``--holdout-families``).
        holdout_scans: how many more scans to hold out, chosen with ``seed`` among
            the remaining ones, or their dataset names.
        seed: seed of that choice.

    Returns:
        The split; no training dataset belongs to a held-out family.

    Raises:
        WorldError: an unknown family or dataset, a count out of range, or a
            split that leaves nothing to train on.
    """
    if isinstance(manifest, (str, Path)):
        manifest = read_manifest(manifest)
    rows = manifest.to_dict("records") if hasattr(manifest, "to_dict") else list(manifest)
    family_of = {str(r["dataset"]): str(r["family"]) for r in rows}
    families = sorted(set(family_of.values()))
    held_families = sorted({str(f) for f in holdout_families})
    unknown = [f for f in held_families if f not in families]
    if unknown:
        raise WorldError(f"holdout families {unknown} are not in the manifest; "
                         f"expected some of {families}")
    rest = sorted(d for d, f in family_of.items() if f not in held_families)
    if not rest:
        raise WorldError("the hold-out leaves no scan to train on; hold out fewer families")
    if isinstance(holdout_scans, int):
        if not 0 <= holdout_scans < len(rest):
            raise WorldError(f"holdout_scans={holdout_scans}; expected 0 to {len(rest) - 1} "
                             f"({len(rest)} scans outside the held-out families)")
        chosen = set(np.random.default_rng(seed).choice(rest, holdout_scans, replace=False))
    else:
        chosen = {str(d) for d in holdout_scans}
        missing = sorted(chosen - set(family_of))
        if missing:
            raise WorldError(f"holdout scans {missing} are not in the manifest")
    train = [d for d in rest if d not in chosen]
    if not train:
        raise WorldError("the hold-out leaves no scan to train on; hold out fewer")
    heldout = sorted(d for d in family_of if d not in train)
    return FamilySplit(train=train, heldout=heldout, heldout_families=held_families)


def default_suite_dir(cache_dir: str | Path | None = None) -> Path:
    """Where the default tuning suite lives: ``<cache>/tuning-suite-<version>-s<seed>-n<n>``.

    ``cache_dir`` defaults to ``$ALIGNTUNE_CACHE_DIR`` or ``runs/cache``
    (:func:`tuner.sim.surfaces.default_cache_dir`).
    """
    from tuner.sim.surfaces import default_cache_dir

    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return root / f"tuning-suite-{WORLD_VERSION}-s{DEFAULT_SUITE_SEED}-n{DEFAULT_SUITE_SIZE}"


def ensure_tuning_suite(cache_dir: str | Path | None = None) -> Path:
    """The default tuning suite's folder, written once (atomically) when missing.

    The suite is written into a private temporary folder beside the target and
    renamed into place, so concurrent ``tune`` invocations never see half a
    suite: the first rename wins, the others discard their copy.

    Returns:
        The folder (``manifest.yaml``, the bundled eight and the generated scans).
    """
    import os
    import shutil
    import tempfile

    target = default_suite_dir(cache_dir)
    if (target / MANIFEST_NAME).is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        write_tuning_suite(scratch)
        try:
            os.rename(scratch, target)
        except OSError:  # another process got there first (or a stale, empty folder)
            if not (target / MANIFEST_NAME).is_file():
                raise
    finally:
        if scratch.exists():
            shutil.rmtree(scratch, ignore_errors=True)
    return target
