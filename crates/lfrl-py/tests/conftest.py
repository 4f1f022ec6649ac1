"""Shared helpers: the `lfrl` binary the rollout comparisons run."""

import os
import pathlib
import shutil

import pytest

REPO = pathlib.Path(__file__).resolve().parents[3]


def lfrl_binary():
    """$LFRL_BIN, else the release build in $CARGO_TARGET_DIR or the repository's target/."""
    if os.environ.get("LFRL_BIN"):
        return pathlib.Path(os.environ["LFRL_BIN"])
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    candidate = target / "release" / "lfrl"
    if candidate.exists():
        return candidate
    found = shutil.which("lfrl")
    return pathlib.Path(found) if found else candidate


@pytest.fixture(scope="session")
def lfrl_bin():
    path = lfrl_binary()
    # Fail, not skip: CI builds the binary before the Python tests.
    assert path.exists(), f"the lfrl binary is not at {path}: build it (cargo build --release -p lfrl-cli) or set LFRL_BIN"
    return path
