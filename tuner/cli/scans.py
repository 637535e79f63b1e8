"""``aligntune scans generate|plot``: write a seeded scan world, or picture one.

``generate --n N --seed S [--families a,b] --out DIR`` writes N scan CSVs
(31 x 31 at 4 V, watts) and ``DIR/manifest.yaml`` (see :mod:`tuner.sim.world`);
``--tuning-suite`` adds the bundled eight (family ``bundled``). ``plot --scans
DIR --out PNG`` draws the first ``--per-family`` scans of every family.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tuner.cli.args import int_at_least


def _families(text: str) -> list[str]:
    from tuner.sim.world import FAMILIES

    names = [item.strip() for item in text.split(",") if item.strip()]
    unknown = [n for n in names if n not in FAMILIES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown families {unknown or [text]}; expected some of {','.join(FAMILIES)}"
        )
    return names


def add_parser(subparsers: Any) -> None:
    """Register ``scans generate`` and ``scans plot`` on an ``add_subparsers()`` object."""
    scans = subparsers.add_parser("scans", help="generate or picture a seeded scan world")
    sub = scans.add_subparsers(dest="scans_command", required=True,
                               parser_class=type(scans))
    p = sub.add_parser("generate", help="write N seeded scan CSVs and manifest.yaml")
    p.add_argument("--n", type=int_at_least(1), required=True, help="number of scans")
    p.add_argument("--seed", type=int_at_least(0), required=True, help="world seed (>= 0)")
    p.add_argument("--families", type=_families,
                   help="comma-separated families, drawn in turn (default: all)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--tuning-suite", action="store_true",
                   help="also copy the bundled eight in (family 'bundled')")
    p.set_defaults(func=run_scans_generate)
    p = sub.add_parser("plot", help="picture a few scans of every family of a world")
    p.add_argument("--scans", type=Path, required=True, help="folder with manifest.yaml")
    p.add_argument("--per-family", type=int_at_least(1), default=3, help="scans per family")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.set_defaults(func=run_scans_plot)


def run_scans_generate(args: argparse.Namespace) -> int:
    """Write the world; print one line naming the folder, count and families."""
    from tuner.sim.world_files import write_tuning_suite, write_world

    if args.tuning_suite:
        manifest = write_tuning_suite(args.out, args.n, args.seed, args.families)
    else:
        manifest = write_world(args.out, args.n, args.seed, args.families)
    families = ",".join(args.families) if args.families else "all families"
    print(f"wrote {args.n} scans (seed {args.seed}, {families}) and {manifest}",
          file=sys.stdout)
    return 0


def _knob_label(row: dict[str, Any]) -> str:
    """The family's own knob and the meter noise, for a panel title."""
    p = row.get("params") or {}
    lobe, mode = p.get("secondary_lobe") or {}, p.get("higher_order") or {}
    own = {
        "elliptic": lambda: f"e {p['ellipticity']:.2f}, rot {p['rotation_deg']:.0f} deg",
        "two_lobe": lambda: f"lobe {lobe.get('amplitude_rel', 0):.0%}",
        "higher_order": lambda: f"LP11 {mode.get('fraction', 0):.0%}",
        "fringes": lambda: f"FP {p['ripple_depth']:.0%} / {p['ripple_period_v']:.0f} V",
        "skew": lambda: f"skew {p['asymmetry']:.2f}",
        "near_edge": lambda: f"peak ({p['peak_x_v']:.0f}, {p['peak_y_v']:.0f}) V",
        "dim": lambda: f"peak {p['peak_power_w'] / p['noise_floor_w']:.0f} x floor",
    }.get(row["family"], lambda: f"MFD {p.get('mfd_um', float('nan')):.1f} um")
    return f"{own()}, noise {100 * p.get('meter_noise_rel', float('nan')):.1f} %"


def run_scans_plot(args: argparse.Namespace) -> int:
    """Draw ``--per-family`` scans per family (one column each) as dBm heatmaps to ``--out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from algorithms.files import atomic_write
    from tuner.sim.scans import read_scan
    from tuner.sim.world_files import read_manifest

    by_family: dict[str, list[dict[str, Any]]] = {}
    for row in read_manifest(args.scans):
        by_family.setdefault(row["family"], []).append(row)
    k = args.per_family
    fig, axes = plt.subplots(k, len(by_family), figsize=(2.5 * len(by_family), 2.55 * k + 0.6),
                             squeeze=False, constrained_layout=True)
    image = None
    for c, (family, items) in enumerate(by_family.items()):
        axes[0][c].set_title(family, fontsize=11, fontweight="bold", pad=16)
        for r in range(k):
            ax = axes[r][c]
            ax.set_xticks([])
            ax.set_yticks([])
            if r >= len(items):
                ax.axis("off")
                continue
            scan = read_scan(args.scans / items[r]["file"])
            order = np.lexsort((scan.x_v, scan.y_v))
            xs_v, ys_v = np.unique(scan.x_v), np.unique(scan.y_v)
            grid = scan.power_w[order].reshape(ys_v.size, xs_v.size)
            with np.errstate(divide="ignore"):
                dbm = 10.0 * np.log10(grid / 1e-3)
            image = ax.imshow(dbm, origin="lower", cmap="viridis", vmin=-90, vmax=-10,
                              extent=(xs_v[0], xs_v[-1], ys_v[0], ys_v[-1]))
            ax.contour(xs_v, ys_v, grid / grid.max(), levels=(0.3, 0.6, 0.8, 0.95),
                       colors="white", linewidths=0.5)
            ax.text(0.5, 1.02, _knob_label(items[r]), transform=ax.transAxes, ha="center",
                    va="bottom", fontsize=6.5)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.6, label="power (dBm)")
    fig.suptitle(f"scan world {args.scans.name}: 0-120 V rasters at 4 V; "
                 "white: 30/60/80/95 % of each scan's max (linear)")
    atomic_write(args.out, lambda handle: fig.savefig(handle, format="png", dpi=80))
    plt.close(fig)
    print(args.out)
    return 0
