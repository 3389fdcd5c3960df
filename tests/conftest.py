"""Fixtures every test module gets: nothing a test writes lands outside pytest's temp folders."""

from __future__ import annotations

import os
import signal

import pytest

# A shell without job control starts a background command (`.ci/run &` in a script) with
# SIGINT ignored, and every process it starts inherits that: the Ctrl-C tests would then
# interrupt nothing. Python's own handler is what a person's terminal gives the programs
# (an ignored SIGINT after exec becomes SIG_DFL again only if the parent's handler is not
# SIG_IGN), so the test processes put it back before any test starts a program.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True, scope="session")
def _library_scratch_in_pytest_tmp(tmp_path_factory: pytest.TempPathFactory) -> None:
    # SB3's default logger makes an SB3-<date> folder in the system's temp directory on every
    # learn() of a model without a logger of its own, and torch an inductor cache folder there
    # when an optimizer first steps; both go to pytest's temp folders instead.
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(tmp_path_factory.mktemp("torchinductor"))
