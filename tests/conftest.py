"""Shared fixtures: paths to the shared meshes and a temporary output folder."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
MESHES = SHARED / "meshes"


@pytest.fixture(scope="session")
def meshes_dir() -> Path:
    """The folder of the 133 shared meshes (../shared/meshes)."""
    if not MESHES.is_dir():
        pytest.fail(f"shared meshes not found at {MESHES}")
    return MESHES
