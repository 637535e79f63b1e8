"""``aligntune scans generate|plot``: write a seeded scan world, or picture one.

``generate --n N --seed S [--families a,b] --out DIR`` writes N scan CSVs
(31 x 31 at 4 V, watts) and ``DIR/manifest.yaml`` (see :mod:`tuner.sim.world`);
``--tuning-suite`` adds the bundled eight (family ``bundled``). ``plot --scans
DIR --out PNG`` draws the first ``--per-family`` scans of every family.
``convert IN --out OUT.csv`` writes any accepted scan file (um, mW, dBm, a
matrix: :func:`tuner.sim.scans.read_scan_layout`) as the canonical ``x, y,
power`` CSV; ``show FILE`` prints how it was read.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tuner.cli.args import int_at_least
from tuner.errors import CliError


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
    """Register ``scans generate|plot|convert|show`` on an ``add_subparsers()`` object."""
    scans = subparsers.add_parser("scans", help="generate, picture, convert or show scans")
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
    p = sub.add_parser("convert", help="write a scan file (um, mW, dBm, matrix) as x,y,power CSV")
    p.add_argument("input", type=Path, metavar="IN", help="scan file in any accepted form")
    p.add_argument("--out", type=Path, required=True, help="canonical CSV to write (V, V, W)")
    p.set_defaults(func=run_scans_convert)
    p = sub.add_parser("show", help="print how a scan file is read: grid, ranges, floor, peak")
    p.add_argument("file", type=Path, metavar="FILE", help="scan file in any accepted form")
    p.set_defaults(func=run_scans_show)


def run_scans_generate(args: argparse.Namespace) -> int:
    """Write the world; print one line naming the folder, count and families."""
    from tuner.report.folders import staged_folder
    from tuner.sim.world_files import write_tuning_suite, write_world

    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {str(args.out)!r} is a file; expected a folder (new or existing)")
    write = write_tuning_suite if args.tuning_suite else write_world
    with staged_folder(args.out) as stage:  # every scan and the manifest, or nothing
        manifest = args.out / write(stage, args.n, args.seed, args.families).name
    families = ",".join(args.families) if args.families else "all families"
    print(f"wrote {args.n} scans (seed {args.seed}, {families}) and {manifest}",
          file=sys.stdout)
    return 0


def run_scans_convert(args: argparse.Namespace) -> int:
    """Read ``IN`` in any accepted form and write it as ``x, y, power`` (V, V, W), atomically."""
    from tuner.errors import CliError
    from tuner.sim.scans import read_scan_layout, write_scan

    if args.out.resolve() == args.input.resolve():
        raise CliError(f"--out {str(args.out)!r} is the input file; expected another path")
    scan, layout = read_scan_layout(args.input)
    write_scan(scan, args.out)
    read = ", ".join(f"{layout.columns[q]} ({layout.units[q]})" for q in ("x", "y", "power"))
    print(f"wrote {args.out}: {scan.x_v.size} points read as {layout.layout} {read}")
    return 0


def _dbm(power_w: float) -> str:
    """``power_w`` in dBm, ``-inf dBm`` for zero."""
    import math

    return f"{10.0 * math.log10(power_w / 1e-3):.2f} dBm" if power_w > 0 else "-inf dBm"


def _grid_line(x_v: Any, y_v: Any) -> str:
    """``31 x 31 rectangular grid, step 4 V (0.5 um)``, or the count of scattered points."""
    import numpy as np

    from algorithms.stage import VOLTS_PER_UM

    xs_v, ys_v = np.unique(x_v), np.unique(y_v)
    if xs_v.size * ys_v.size != x_v.size:
        return f"{x_v.size} scattered points ({xs_v.size} distinct x, {ys_v.size} distinct y)"
    steps = np.concatenate([np.diff(xs_v), np.diff(ys_v)])
    pitch = (f", step {steps[0]:g} V ({steps[0] / VOLTS_PER_UM:g} um)"
             if np.allclose(steps, steps[0], rtol=1e-9, atol=1e-12) else ", uneven steps")
    return f"{xs_v.size} x {ys_v.size} rectangular grid{pitch}"


def run_scans_show(args: argparse.Namespace) -> int:
    """Print what ``FILE`` was read as: layout, grid, ranges in V and um, power in W and dBm."""
    import numpy as np

    from algorithms.stage import VOLTS_PER_UM
    from tuner.eval.windows import FLOOR_PERCENTILE, scan_floor_w
    from tuner.sim.scans import read_scan_layout

    scan, layout = read_scan_layout(args.file)
    columns = ", ".join(f"{layout.columns[q]} ({layout.units[q]})" for q in ("x", "y", "power"))
    lines = [f"file: {args.file}", f"layout: {layout.layout}: {columns}",
             f"points: {_grid_line(scan.x_v, scan.y_v)}"]
    for axis, values in (("x", scan.x_v), ("y", scan.y_v)):
        low, high = float(values.min()), float(values.max())
        lines.append(f"{axis}: {low:g} - {high:g} V ({low / VOLTS_PER_UM:g} - "
                     f"{high / VOLTS_PER_UM:g} um)")
    power = scan.power_w
    low, high = float(power.min()), float(power.max())
    lines.append(f"power: {low:.4g} - {high:.4g} W ({_dbm(low)} to {_dbm(high)})")
    floor_w = scan_floor_w(power)
    lines.append(f"floor: {floor_w:.4g} W ({_dbm(floor_w)}), the {FLOOR_PERCENTILE:g}th "
                 "percentile of the readings")
    best = int(np.argmax(power))
    x_v, y_v = float(scan.x_v[best]), float(scan.y_v[best])
    lines.append(f"peak: {high:.4g} W ({_dbm(high)}) at x {x_v:g} V ({x_v / VOLTS_PER_UM:g} um),"
                 f" y {y_v:g} V ({y_v / VOLTS_PER_UM:g} um); {high / floor_w:.3g} x the floor"
                 if floor_w > 0 else f"peak: {high:.4g} W ({_dbm(high)}) at x {x_v:g} V, "
                 f"y {y_v:g} V")
    print("\n".join(lines))
    return 0


#: The manifest knobs each family's panel title reads.
_KNOBS = {"elliptic": ("ellipticity", "rotation_deg"), "fringes": ("ripple_depth",
          "ripple_period_v"), "skew": ("asymmetry",), "near_edge": ("peak_x_v", "peak_y_v"),
          "dim": ("peak_power_w", "noise_floor_w")}


def _manifest_scan(folder: Path, row: Any) -> Path:
    """The scan file a manifest row names, kept inside the manifest's folder.

    Raises:
        CliError: a row without a ``file`` or ``family``, or a path out of ``folder``.
    """
    if not isinstance(row, dict) or not isinstance(row.get("file"), str) or not isinstance(
            row.get("family"), str):
        raise CliError(f"{folder / 'manifest.yaml'}: scan entry {row!r}; expected a mapping "
                       "with 'file' and 'family'")
    path = (folder / row["file"]).resolve()
    if not path.is_relative_to(folder.resolve()):
        raise CliError(f"{folder / 'manifest.yaml'}: file {row['file']!r} is outside the "
                       "folder; expected a scan file inside it")
    return path


def _knob_label(row: dict[str, Any]) -> str:
    """The family's own knob and the meter noise, for a panel title."""
    p = row.get("params") if isinstance(row.get("params"), dict) else {}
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
    if not all(isinstance(p.get(k), (int, float)) for k in _KNOBS.get(row["family"], ())):
        own = lambda: f"{row['family']} (knobs not recorded)"  # noqa: E731 - hand-written manifest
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
        _manifest_scan(args.scans, row)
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
            scan = read_scan(_manifest_scan(args.scans, items[r]))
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
