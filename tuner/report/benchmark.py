"""The paper benchmark: aligners x scenarios x seeds, timed under every regime.

Writes, into one output folder:

* ``results.csv``: one row per aligner x regime x scenario x seed (the DESIGN contract);
* ``paths.jsonl`` (optional): one object per aligner x scenario x seed with every move;
* ``summary.csv`` and ``summary.md``: the paper's Tables 2-5 (steps, time, accuracy,
  success with a bootstrap 95 % interval), beside the paper's own numbers, and the
  expected seconds per die (:mod:`tuner.eval.cost`: extra ``expected_*`` columns in
  the CSV, an extra table in the markdown);
* ``data_profiles_steps.png``, ``data_profiles_time.png``: data profiles per regime (Figure 10);
* ``search_paths.png``: every aligner's path on one scenario (Figure 8; for a fiber
  array, the first die's paths in x, y and tilt); a regime-aware
  aligner's path differs per regime (``paths.jsonl`` holds one per regime, with a
  ``"regime"`` key), and the figure draws its :data:`PATHS_REGIME` path.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import pandas as pd

from algorithms.files import atomic_write_text
from tuner.eval.evaluate import Evaluation, EvaluationSettings, evaluate
from tuner.eval.executors import Executor
from tuner.sim.scenarios import Scenario

#: Scenario whose search paths are drawn (paper Figure 8 uses a window centred
#: on the peak); the first dataset's centre window.
PATHS_OFFSET = (60, 60)
#: Regime whose path a regime-aware aligner shows in ``search_paths.png`` (its first
#: path when the run lacks this regime).
PATHS_REGIME = "HS-H"
#: Cost columns appended to ``summary.csv`` (after the paper's; none renamed).
COST_SUMMARY_COLUMNS = [
    "failure_cost_s", "expected_s_per_die", "expected_s_low", "expected_s_high",
    "expected_au_per_die", "expected_au_low", "expected_au_high",
    "escape_cost_s", "n_lit", "n_dark", "n_ambiguous", "n_detected", "n_undetected",
]


def paper_tables() -> dict[str, Any]:
    """The paper's Tables 1-5 (``tuner/data/paper_tables.json``)."""
    text = resources.files("tuner").joinpath("data/paper_tables.json").read_text()
    return json.loads(text)


@dataclass
class BenchmarkOutput:
    """What a benchmark produced and where."""

    out_dir: Path
    evaluation: Evaluation
    summary: pd.DataFrame
    wall_s: float
    files: list[Path]


def run_benchmark(
    configs: Mapping[str, Mapping[str, Any]],
    scenarios: Sequence[Scenario],
    out_dir: Path,
    settings: EvaluationSettings,
    seeds: Sequence[int] = (0,),
    jobs: int = 1,
    save_paths: bool = False,
    progress: bool = True,
    executor: Executor | None = None,
    failure_cost_s: float | None = None,
    escape_cost_s: float | None = None,
) -> BenchmarkOutput:
    """Run the benchmark (on ``executor``, else ``jobs`` local workers) and write ``out_dir``.

    ``failure_cost_s`` prices a detected failed die in the cost table (None: 60 s),
    ``escape_cost_s`` an undetected one (None: 600 s).
    """
    from tqdm import tqdm

    from tuner.eval.evaluate import is_noisy, make_tasks

    n_runs = len(make_tasks(configs, len(scenarios), seeds, all_seeds=is_noisy(settings)))
    started = time.perf_counter()
    # disable=None: tqdm draws only on a terminal (a redirected log gets no \r frames)
    disable = None if progress else True
    with tqdm(total=n_runs, desc="benchmark", unit="run", disable=disable) as bar:
        evaluation = evaluate(
            configs, scenarios, settings, seeds=seeds, jobs=jobs, progress=bar.update,
            executor=executor,
        )
    wall_s = time.perf_counter() - started
    files = write_outputs(evaluation, scenarios, out_dir, save_paths, failure_cost_s,
                          escape_cost_s)
    summary = pd.read_csv(out_dir / "summary.csv")
    return BenchmarkOutput(out_dir, evaluation, summary, wall_s, files)


def write_outputs(
    evaluation: Evaluation,
    scenarios: Sequence[Scenario],
    out_dir: Path,
    save_paths: bool,
    failure_cost_s: float | None = None,
    escape_cost_s: float | None = None,
) -> list[Path]:
    """Write results, summary tables and figures; return the files written."""
    from tuner.eval.cost import DEFAULT_ESCAPE_COST_S, DEFAULT_FAILURE_COST_S, cost_table
    from tuner.eval.profiles import summary_table
    from tuner.report.plots import plot_data_profiles, plot_search_paths
    from tuner.report.tables import cost_markdown, paper_tables_markdown

    out_dir.mkdir(parents=True, exist_ok=True)
    results = evaluation.results
    files = [atomic_write_text(out_dir / "results.csv", results.to_csv(index=False))]
    if save_paths:
        lines = "".join(json.dumps(p) + "\n" for p in evaluation.paths)
        files.append(atomic_write_text(out_dir / "paths.jsonl", lines))
    summary = summary_table(results)
    cost = cost_table(
        results, DEFAULT_FAILURE_COST_S if failure_cost_s is None else failure_cost_s,
        escape_cost_s=DEFAULT_ESCAPE_COST_S if escape_cost_s is None else escape_cost_s)
    summary = summary.merge(cost[["algorithm", "regime", *COST_SUMMARY_COLUMNS]],
                            on=["algorithm", "regime"], how="left")
    files.append(atomic_write_text(out_dir / "summary.csv", summary.to_csv(index=False)))
    from tuner.eval.arrays import ArrayProblem

    array_run = bool(scenarios) and isinstance(scenarios[0], ArrayProblem)
    # the paper has no fiber-array figures: array tables stand alone
    markdown = paper_tables_markdown(summary, paper=None if array_run else paper_tables())
    markdown += "\n" + cost_markdown(cost)
    files.append(atomic_write_text(out_dir / "summary.md", markdown))
    files.append(plot_data_profiles(results, out_dir / "data_profiles_steps.png", by="steps"))
    files.append(plot_data_profiles(results, out_dir / "data_profiles_time.png", by="time_au"))
    if array_run:  # fiber array: paths in x, y and tilt
        from tuner.report.plots import plot_array_paths

        problem = scenarios[0]
        moves = figure_paths(evaluation.paths, problem.scenario_id)
        files.append(plot_array_paths(problem.die(), moves, out_dir / "search_paths.png"))
        return [Path(f) for f in files]
    scenario = _paths_scenario(scenarios)
    paths = figure_paths(evaluation.paths, scenario.scenario_id)
    files.append(
        plot_search_paths(
            scenario.grid_w,
            paths,
            out_dir / "search_paths.png",
            title=f"Search paths on {scenario.scenario_id}",
        )
    )
    return [Path(f) for f in files]


def figure_paths(
    paths: Sequence[Mapping[str, Any]], scenario_id: str, regime: str = PATHS_REGIME
) -> dict[str, list[tuple[float, ...]]]:
    """Each aligner's path on ``scenario_id`` for the search-paths figure.

    The first seed's path; for a regime-aware aligner (paths carrying ``"regime"``)
    the path of ``regime`` when present, else its first path.
    """
    chosen: dict[str, Mapping[str, Any]] = {}
    for p in sorted(paths, key=lambda p: p["seed"]):
        if p["scenario_id"] != scenario_id:
            continue
        held = chosen.get(p["algorithm"])
        better = (held is not None and held["seed"] == p["seed"]
                  and held.get("regime") != regime and p.get("regime") == regime)
        if held is None or better:
            chosen[p["algorithm"]] = p
    return {name: [tuple(m) for m in p["moves"]] for name, p in chosen.items()}


def _paths_scenario(scenarios: Sequence[Scenario]) -> Scenario:
    for scenario in scenarios:
        if (scenario.offset_x, scenario.offset_y) == PATHS_OFFSET:
            return scenario
    return scenarios[0]
