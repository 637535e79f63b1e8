"""From runs to numbers: timing regimes, evaluation (runs -> result rows), data profiles
and scores.
"""
