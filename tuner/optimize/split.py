"""The training / held-out split of a study's problems.

The split holds out whole scans (the nine windows of one scan are correlated),
chosen with the study's seed or by name; on a suite with a ``manifest.yaml``
(:mod:`tuner.sim.world`) it first holds out whole *families* of dies
(:func:`tuner.sim.world_files.split_by_family`), so the held-out figure
measures kinds of die the tuner never saw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tuner.errors import StudyError
from tuner.sim.scenarios import Scenario


@dataclass(frozen=True)
class Split:
    """Training and held-out scenarios, split by whole scans (and whole families)."""

    train: list[Scenario]
    heldout: list[Scenario]
    heldout_families: list[str] = field(default_factory=list)

    @property
    def train_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.train})

    @property
    def heldout_datasets(self) -> list[str]:
        return sorted({s.dataset for s in self.heldout})


def split_scenarios(
    scenarios: Sequence[Scenario], holdout: int | Sequence[str], seed: int,
    holdout_families: int | Sequence[str] = 0, scans_dir: Path | None = None,
) -> Split:
    """Hold out whole families (suites with a manifest), then whole scans.

    Args:
        scenarios: the suite.
        holdout: scans to hold out besides the families: a count chosen with
            ``seed``, or dataset names.
        seed: seed of both choices.
        holdout_families: families held out whole: a count chosen with ``seed``
            among the generated families (never ``bundled``), or names. Needs
            ``scans_dir`` with a ``manifest.yaml``; without one a count is ignored
            (today's scan split) and names are refused.
        scans_dir: the suite's folder (None: the bundled scans, no manifest).
    """
    manifest = _manifest(scans_dir)
    if manifest is None:
        if not isinstance(holdout_families, int) and holdout_families:
            raise StudyError(
                f"--holdout-families {','.join(holdout_families)}: "
                f"{scans_dir or 'the bundled scans'}"
                " has no manifest.yaml naming families; expected a folder written by "
                "'aligntune scans generate' (or the default tuning suite)"
            )
        return _split_scans(scenarios, holdout, seed)
    return _split_families(scenarios, manifest, holdout, seed, holdout_families)


def _manifest(scans_dir: Path | None) -> list[dict[str, Any]] | None:
    from tuner.sim.world_files import MANIFEST_NAME, read_manifest

    if scans_dir is None or not (Path(scans_dir) / MANIFEST_NAME).is_file():
        return None
    return read_manifest(scans_dir)


def _split_families(scenarios: Sequence[Scenario], manifest: list[dict[str, Any]],
                    holdout: int | Sequence[str], seed: int,
                    holdout_families: int | Sequence[str]) -> Split:
    from tuner.errors import WorldError
    from tuner.sim.world_files import split_by_family

    present = {s.dataset for s in scenarios}
    rows = [r for r in manifest if str(r["dataset"]) in present]
    if isinstance(holdout_families, int):
        generated = sorted({str(r["family"]) for r in rows} - {"bundled"})
        if not 0 <= holdout_families < max(len(generated), 1):
            raise StudyError(
                f"holdout_families={holdout_families}; expected 0 to {max(len(generated) - 1, 0)} "
                f"(the suite has {len(generated)} generated families)"
            )
        families = sorted(np.random.default_rng([seed, 7]).choice(
            generated, holdout_families, replace=False)) if holdout_families else []
    else:
        families = list(holdout_families)
    try:
        split = split_by_family(rows, families, holdout, seed)
    except WorldError as exc:
        raise StudyError(str(exc)) from None
    chosen = set(split.heldout)
    return Split(train=[s for s in scenarios if s.dataset not in chosen],
                 heldout=[s for s in scenarios if s.dataset in chosen],
                 heldout_families=[str(f) for f in split.heldout_families])


def _split_scans(
    scenarios: Sequence[Scenario], holdout: int | Sequence[str], seed: int
) -> Split:
    """Hold out whole scans: ``holdout`` of them chosen with ``seed``, or by name."""
    datasets = sorted({s.dataset for s in scenarios})
    if isinstance(holdout, int):
        if not 0 <= holdout < len(datasets):
            raise StudyError(
                f"holdout={holdout} scans; expected 0 to {len(datasets) - 1} "
                f"(the suite has {len(datasets)})"
            )
        chosen = set(np.random.default_rng(seed).choice(datasets, holdout, replace=False))
    else:
        chosen = set(holdout)
        unknown = chosen - set(datasets)
        if unknown:
            raise StudyError(
                f"holdout scans {sorted(unknown)} are not in the suite; expected some of {datasets}"
            )
        if chosen == set(datasets):
            raise StudyError("holdout leaves no scan to train on; hold out fewer")
    train = [s for s in scenarios if s.dataset not in chosen]
    heldout = [s for s in scenarios if s.dataset in chosen]
    return Split(train=train, heldout=heldout)


def training_order(scenarios: Sequence[Scenario], seed: int) -> list[Scenario]:
    """A fixed shuffle, so each intermediate report covers a mix of scans."""
    order = np.random.default_rng(seed).permutation(len(scenarios))
    return [scenarios[i] for i in order]
