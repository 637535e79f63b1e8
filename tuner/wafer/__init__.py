"""Wafer campaigns: dies in probe order, a spatial predictor, hinted alignment."""
