#!/usr/bin/env bash
# The store behind docs/registry.md and its screenshots: a Fix-Grad study on the bundled
# scans, exported with --register as it improves. Run from an empty folder:
#   bash /path/to/aligntune/docs/registry/demo.sh
set -euo pipefail
AT="${AT:-aligntune}"  # or: AT="python -m tuner.cli.main"
SCANS="$(python -c 'from tuner.sim.scans import bundled_scans_dir; print(bundled_scans_dir())')"
STUDY=(--storage sqlite:///optuna.db)
TUNE=(tune --algorithm fix_grad --regime HS-H --scans "$SCANS" --holdout 3 --seeds 1
      "${STUDY[@]}" --tracking-uri "sqlite:///$PWD/mlflow.db" --quiet)
export MLFLOW_TRACKING_URI="sqlite:///$PWD/mlflow.db"
enqueue() {  # the paper default (trial 0) with some params changed runs next
  python - "$1" <<'PY'
import json, sys, optuna
study = optuna.load_study(study_name="fix_grad-HS-H", storage="sqlite:///optuna.db")
study.enqueue_trial({**study.trials[0].params, **json.loads(sys.argv[1])})
PY
}
$AT "${TUNE[@]}" --trials 16
$AT export --study-name fix_grad-HS-H "${STUDY[@]}" --out exports/v1.yaml --register
enqueue '{"reuse_measurements": true}'
$AT "${TUNE[@]}" --trials 1
$AT export --study-name fix_grad-HS-H "${STUDY[@]}" --out exports/v2.yaml --register
enqueue '{"reuse_measurements": true, "remeasure_start": false}'
$AT "${TUNE[@]}" --trials 1
$AT export --study-name fix_grad-HS-H "${STUDY[@]}" --out exports/v3.yaml --register
$AT export --study-name fix_grad-HS-H "${STUDY[@]}" --trial 0 --require better \
  --out exports/refused.yaml --register || true  # a refused gate: nothing registered
$AT export --from-registry aligntune-fix_grad-HS-H@champion --out controller.yaml
cmp controller.yaml exports/v2.yaml && echo "controller.yaml == exports/v2.yaml"
$AT compare
printf 'scenario_id\nscan_01_x060_y060\nscan_07_x120_y000\n' > scenarios.csv
mlflow models predict -m models:/aligntune-fix_grad-HS-H@champion -i scenarios.csv \
  -t csv --env-manager local
