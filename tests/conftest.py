"""Shared test fixtures: where the shared data lives, and small loaded inputs.

Data is read from ../shared (beside the checkout), never copied into the repo.
Set FOOTLANDMARKS_SHARED to point elsewhere.
"""
import json
import os

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.environ.get("FOOTLANDMARKS_SHARED", os.path.join(os.path.dirname(REPO), "shared"))
STANDARD = os.path.join(SHARED, "footbench", "standard")
DATA = os.path.join(SHARED, "data")


def _require(path):
    if not os.path.exists(path):
        pytest.fail(f"shared data not found at {path}; set FOOTLANDMARKS_SHARED to the shared folder")
    return path


@pytest.fixture(scope="session")
def standard_dir():
    return _require(STANDARD)


@pytest.fixture(scope="session")
def data_dir():
    return _require(DATA)


def _template(standard_dir, resolution):
    """(vertices, faces, landmarks dict) of a footbench source template."""
    from footlandmarks.core.meshio import read_mesh
    m = read_mesh(os.path.join(standard_dir, "source", f"template_{resolution}.ply"))
    with open(os.path.join(standard_dir, "source", "template_landmarks.json")) as f:
        lm = json.load(f)["landmarks"]
    return m.vertices, m.faces, {k: np.array(v) for k, v in lm.items()}


@pytest.fixture(scope="session")
def template_2k(standard_dir):
    return _template(standard_dir, "2k")


@pytest.fixture(scope="session")
def template_5k(standard_dir):
    return _template(standard_dir, "5k")


def load_case(standard_dir, case_id):
    from footlandmarks.core.meshio import read_mesh
    m = read_mesh(os.path.join(standard_dir, "cases", case_id + ".ply"))
    with open(os.path.join(standard_dir, "cases", case_id + ".json")) as f:
        truth = json.load(f)
    return m, truth
