"""The ``aligntune`` command line: one module per command group
(:mod:`tuner.cli.main` is the entry).
"""
