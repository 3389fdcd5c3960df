"""Fixtures every test module gets: nothing a test writes lands outside pytest's temp folders."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _library_scratch_in_pytest_tmp(tmp_path_factory: pytest.TempPathFactory) -> None:
    # SB3's default logger makes an SB3-<date> folder in the system's temp directory on every
    # learn() of a model without a logger of its own, and torch an inductor cache folder there
    # when an optimizer first steps; both go to pytest's temp folders instead.
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(tmp_path_factory.mktemp("torchinductor"))
