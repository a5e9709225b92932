"""Reading a footbench suite: its index, its cases with ground truth, its source templates."""
from __future__ import annotations

import json
import os

from .core.errors import FootLandmarksError
from .core.landmarks import read_landmarks
from .core.meshio import read_mesh


def load_index(suite_dir: str, n_cases: int | None = None) -> list[dict]:
    path = os.path.join(suite_dir, "index.json")
    if not os.path.isfile(path):
        raise FootLandmarksError(f"{suite_dir}: not a footbench suite (no index.json)")
    with open(path) as f:
        cases = json.load(f)["cases"]
    return cases[:n_cases] if n_cases else cases


def load_case(suite_dir: str, case_id: str):
    """(mesh, ground-truth dict, factor to millimetres) of one case."""
    mesh = read_mesh(os.path.join(suite_dir, "cases", case_id + ".ply"))
    with open(os.path.join(suite_dir, "cases", case_id + ".json")) as f:
        truth = json.load(f)
    return mesh, truth, (1.0 if truth.get("units") == "mm" else 1000.0)


def iter_cases(suite_dir: str, n_cases: int | None = None):
    """(case id, mesh, truth, to_mm) for the suite's cases in order."""
    for c in load_index(suite_dir, n_cases):
        yield (c["id"], *load_case(suite_dir, c["id"]))


def source_template(suite_dir: str, resolution: str = "5k"):
    """(mesh, landmarks) of the suite's template at a resolution (2k, 5k, 10k, full)."""
    src = os.path.join(suite_dir, "source")
    return (read_mesh(os.path.join(src, f"template_{resolution}.ply")),
            read_landmarks(os.path.join(src, "template_landmarks.json")))
