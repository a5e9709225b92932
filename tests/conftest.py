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


@pytest.fixture(scope="session")
def template_2k(standard_dir):
    """(vertices, faces, landmarks dict) of the footbench 2k template."""
    from footlandmarks.core.meshio import read_mesh
    m = read_mesh(os.path.join(standard_dir, "source", "template_2k.ply"))
    with open(os.path.join(standard_dir, "source", "template_landmarks.json")) as f:
        lm = json.load(f)["landmarks"]
    return m.vertices, m.faces, {k: np.array(v) for k, v in lm.items()}


@pytest.fixture(scope="session")
def template_5k(standard_dir):
    from footlandmarks.core.meshio import read_mesh
    m = read_mesh(os.path.join(standard_dir, "source", "template_5k.ply"))
    with open(os.path.join(standard_dir, "source", "template_landmarks.json")) as f:
        lm = json.load(f)["landmarks"]
    return m.vertices, m.faces, {k: np.array(v) for k, v in lm.items()}


def load_case(standard_dir, case_id):
    from footlandmarks.core.meshio import read_mesh
    m = read_mesh(os.path.join(standard_dir, "cases", case_id + ".ply"))
    with open(os.path.join(standard_dir, "cases", case_id + ".json")) as f:
        truth = json.load(f)
    return m, truth
