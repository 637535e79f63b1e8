"""The production boundary: `algorithms` runs without the tuning stack."""

from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN = ("tuner", "search_spaces", "optuna", "mlflow", "pandas", "matplotlib")


def test_algorithms_imports_none_of_the_tuning_stack() -> None:
    # Every aligner module imported (the registry is lazy): the BO ones bring BoTorch.
    code = (
        "import json, sys, algorithms; "
        "[algorithms.REGISTRY[name] for name in algorithms.REGISTRY]; "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout
    loaded = set(json.loads(out))
    assert "algorithms" in loaded and "botorch" in loaded
    assert not loaded & set(FORBIDDEN), sorted(loaded & set(FORBIDDEN))
