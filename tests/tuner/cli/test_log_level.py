"""`aligntune --log-level`: aligntune's loggers at the level asked, one handler, bad values."""

from __future__ import annotations

import logging

import pytest

from tuner.cli.main import configure_logging, main


@pytest.fixture
def restore_logging():
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    levels = {name: logging.getLogger(name).level for name in ("algorithms", "tuner")}
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    for name, old in levels.items():
        logging.getLogger(name).setLevel(old)


def _ours() -> list[logging.Handler]:
    return [h for h in logging.getLogger().handlers if getattr(h, "aligntune", False)]


def test_the_level_applies_to_aligntune_only_and_one_handler_is_added(restore_logging) -> None:
    assert main(["--log-level", "debug", "regimes"]) == 0
    assert logging.getLogger("algorithms").level == logging.DEBUG
    assert logging.getLogger("tuner.eval.executors").getEffectiveLevel() == logging.DEBUG
    assert logging.getLogger("matplotlib").getEffectiveLevel() >= logging.WARNING
    configure_logging("ERROR")
    assert len(_ours()) == 1
    assert logging.getLogger("tuner").level == logging.ERROR


def test_the_default_is_warning(restore_logging) -> None:
    assert main(["regimes"]) == 0
    assert logging.getLogger("tuner").level == logging.WARNING


def test_a_record_is_one_prefixed_line_on_stderr(restore_logging, capsys) -> None:
    configure_logging("INFO")
    capsys.readouterr()
    handler = _ours()[0]
    record = logging.LogRecord("tuner.optimize.run", logging.INFO, __file__, 1,
                               "aligntune-worker-0 started (pid %s)", (42,), None)
    assert handler.format(record) == (
        "aligntune: INFO: tuner.optimize.run: aligntune-worker-0 started (pid 42)"
    )


def test_a_bad_level_is_one_line_and_exit_2(capsys) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--log-level", "loud", "regimes"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "argument --log-level: invalid choice: 'LOUD'" in err
    assert len(err.strip().splitlines()) == 1


def test_the_level_is_handed_to_spawned_processes(restore_logging) -> None:
    from tuner.logs import inherit_logging, inherited_level

    root = logging.getLogger()
    root.handlers[:] = [h for h in root.handlers if not getattr(h, "aligntune", False)]
    assert inherited_level() is None  # never configured: a worker leaves logging alone
    inherit_logging(None)
    assert not _ours()
    configure_logging("INFO")
    assert inherited_level() == "INFO"
    inherit_logging("DEBUG")  # what a worker does with its parent's level
    assert logging.getLogger("tuner").level == logging.DEBUG and len(_ours()) == 1


@pytest.mark.slow
def test_tune_workers_log_at_the_parents_level(restore_logging, scans, tmp_path,
                                               capfd: pytest.CaptureFixture[str]) -> None:
    code = main(["--log-level", "info", "tune", "--algorithm", "fix_grad", "--regime", "HS-H",
                 "--scans", str(scans), "--holdout", "1", "--holdout-families", "0",
                 "--noise", "0,0", "--seeds", "1", "--compute", "excluded", "--trials", "2",
                 "--n-workers", "2", "--storage", f"journal:{tmp_path / 'study.log'}",
                 "--no-tracking", "--quiet"])
    err = capfd.readouterr().err
    assert code == 0, err
    for index in (0, 1):  # each worker's own record, written from its own process
        assert (f"aligntune: INFO: tuner.optimize.run: worker {index} (pid " in err), err
