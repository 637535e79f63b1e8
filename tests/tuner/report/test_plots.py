"""Tests of tuner.report.plots: the figures write readable PNGs without leaking pyplot state."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from tuner.eval.profiles import DEFAULT_SCORE_BOUNDS_AU, PAPER_ORDER
from tuner.report.plots import algorithm_colour, plot_data_profiles, plot_search_paths


def _results(seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for k, algorithm in enumerate(PAPER_ORDER):
        for regime, scale in {"HS-H": 1.0, "HS-NH": 0.5, "LS-H": 10.0, "LS-NH": 5.0}.items():
            for problem in range(12):
                time_au = scale * (k + 1) * rng.lognormal(0.0, 0.3)
                rows.append(
                    {
                        "algorithm": algorithm, "regime": regime,
                        "scenario_id": f"s{problem // 3}", "seed": problem % 3,
                        "steps": 10 * (k + 1) + problem, "time_s": 0.1 * time_au,
                        "time_au": time_au, "accuracy": 0.98,
                        "success": bool(rng.random() < 0.9),
                        "error": "" if problem else "StageLimitError: out of range",
                    }
                )
    return pd.DataFrame(rows)


def _read_png(path: Path) -> np.ndarray:
    assert path.exists() and path.stat().st_size > 0
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    return image


@pytest.mark.parametrize("by", ["steps", "time_au", "time_s"])
def test_plot_data_profiles_writes_png(tmp_path: Path, by: str) -> None:
    out = plot_data_profiles(
        _results(), tmp_path / "sub" / f"profile_{by}.png", by=by,  # type: ignore[arg-type]
        bounds_au=DEFAULT_SCORE_BOUNDS_AU,
    )
    image = _read_png(out)
    assert image.std() > 0.01  # not a blank canvas
    assert [p.name for p in out.parent.iterdir()] == [out.name]  # no temp file left


def test_plot_data_profiles_single_regime_and_bad_input(tmp_path: Path) -> None:
    results = _results()
    _read_png(plot_data_profiles(results[results["regime"] == "LS-H"], tmp_path / "one.png"))
    with pytest.raises(ValueError, match="by="):
        plot_data_profiles(results, tmp_path / "bad.png", by="moves")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="no rows"):
        plot_data_profiles(results.iloc[:0], tmp_path / "empty.png")


def _surface() -> np.ndarray:
    x_v = np.arange(121.0)
    return 1e-3 * np.exp(-((x_v[:, None] - 80) ** 2 + (x_v[None, :] - 30) ** 2) / 400)


def test_plot_search_paths_writes_png(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    paths = {a: [tuple(p) for p in rng.uniform(0, 120, (15, 2))] for a in PAPER_ORDER}
    powers = {"local_bo": list(rng.uniform(0, 1e-3, 15))}
    out = plot_search_paths(_surface(), paths, tmp_path / "paths.png", measured_powers=powers)
    assert _read_png(out).std() > 0.01


def test_plot_search_paths_draws_all_nine(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    names = [*PAPER_ORDER, "peak_fit", "cost_aware_bo"]
    paths = {a: [tuple(p) for p in rng.uniform(0, 120, (6, 2))] for a in names}
    assert _read_png(plot_search_paths(_surface(), paths, tmp_path / "nine.png")).std() > 0.01


def test_plot_search_paths_validates(tmp_path: Path) -> None:
    paths = {"cross": [(0.0, 0.0), (60.0, 60.0)]}
    with pytest.raises(ValueError, match="expected 2"):
        plot_search_paths(_surface(), paths, tmp_path / "p.png", measured_powers={"cross": [1.0]})
    with pytest.raises(ValueError, match="2-D"):
        plot_search_paths(np.zeros(5), paths, tmp_path / "p.png")
    too_many = {f"a{i}": [(1.0, 1.0)] for i in range(13)}
    with pytest.raises(ValueError, match="13 aligners"):
        plot_search_paths(_surface(), too_many, tmp_path / "p.png")


def test_no_pyplot_figures_leak(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    plot_data_profiles(_results(), tmp_path / "a.png")
    plot_search_paths(_surface(), {"fix_grad": [(1.0, 2.0)]}, tmp_path / "b.png")
    assert plt.get_fignums() == before


def test_algorithm_colours_are_stable_and_distinct() -> None:
    colours = [algorithm_colour(a) for a in PAPER_ORDER]
    assert len(set(colours)) == len(PAPER_ORDER)
    # any other name: a tab20 colour picked by CRC32, the same in every process
    import zlib

    from matplotlib import colormaps

    expected = colormaps["tab20"](zlib.crc32(b"my_new_aligner") % 20)
    assert tuple(algorithm_colour("my_new_aligner")) == tuple(expected)


def test_plot_array_paths_writes_png_and_validates(tmp_path: Path) -> None:
    from tuner.report.plots import plot_array_paths
    from tuner.sim.array_card import ArrayDieSpec, make_die

    die = make_die(0, ArrayDieSpec(channels=2))
    paths = {"array_fix_grad": [(10.0, 20.0, 20.0), (40.0, 50.0, 52.0), (60.0, 60.0, 61.0)]}
    assert _read_png(plot_array_paths(die, paths, tmp_path / "a.png")).std() > 0.01
    with pytest.raises(ValueError, match="empty"):
        plot_array_paths(die, {}, tmp_path / "b.png")
