"""Optuna studies: configuration, the objective, creation and resume, workers, storage, samplers."""
