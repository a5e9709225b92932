"""Landmark files (JSON and CSV) and the benchmark's error metric.

JSON is the footbench format, {"landmarks": {"name": [x, y, z]}, ...}; extra
keys (units, side, diagnostics) are kept on read and may be written. CSV is
one landmark per row, ``name,x,y,z``, with an optional header row.
"""
from __future__ import annotations

import csv
import io
import json
import os

import numpy as np

from .errors import FileFormatError, LandmarkError
from . import validate


def read_landmarks(path: str) -> dict:
    """{name: np.array([x, y, z])} from a .json or .csv file (order kept)."""
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise FileFormatError(f"{path}: no such file")
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: not a text file") from None
    if ext == ".json":
        lm = _parse_json(text, path)
    elif ext == ".csv":
        lm = _parse_csv(text, path)
    else:
        raise FileFormatError(f"{path}: landmark files must be .json or .csv")
    try:
        names, C = validate.landmarks(lm, what=f"{path}")
    except LandmarkError as e:
        raise FileFormatError(str(e)) from None
    return {n: C[i] for i, n in enumerate(names)}


def _parse_json(text, path):
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise FileFormatError(f"{path}: invalid JSON ({e.msg}, line {e.lineno})") from None
    if isinstance(data, dict) and "landmarks" in data:
        data = data["landmarks"]
    if not isinstance(data, dict):
        raise FileFormatError(f'{path}: expected {{"landmarks": {{"name": [x, y, z]}}}}')
    return data


def _parse_csv(text, path):
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    out = {}
    for i, r in enumerate(rows):
        if len(r) < 4:
            raise FileFormatError(f"{path}: row {i + 1} needs name,x,y,z")
        try:
            xyz = [float(v) for v in r[1:4]]
        except ValueError:
            if i == 0:
                continue          # a header row
            raise FileFormatError(f"{path}: row {i + 1} has a coordinate that is not a number") from None
        name = r[0].strip()
        if name in out:
            raise FileFormatError(f"{path}: landmark {name!r} appears twice")
        out[name] = xyz
    return out


def write_landmarks_json(path: str, landmarks: dict, **extra) -> None:
    data = {"landmarks": {n: [float(v) for v in np.asarray(p).ravel()[:3]] for n, p in landmarks.items()}}
    data.update(extra)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)


def write_landmarks_csv(path: str, landmarks: dict, extra_columns: dict | None = None) -> None:
    """name,x,y,z[,extra...]; extra_columns maps column name -> {landmark name: value}."""
    extra_columns = extra_columns or {}
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["name", "x", "y", "z", *extra_columns])
        for n, p in landmarks.items():
            p = np.asarray(p, float).ravel()
            w.writerow([n, *(f"{v:.9g}" for v in p[:3]),
                        *(_fmt(col.get(n)) for col in extra_columns.values())])


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return str(v)


def landmark_error(predicted: dict, truth: dict, scale_to_mm: float = 1.0) -> tuple[float, dict]:
    """The paper's metric: mean Euclidean distance over the landmarks both sets name.

    Returns (mean error, {name: error}) multiplied by scale_to_mm (1000 for metres).
    """
    common = [n for n in truth if n in predicted]
    if not common:
        raise LandmarkError("no landmark names in common between prediction and ground truth")
    per = {n: float(np.linalg.norm(np.asarray(predicted[n], float) - np.asarray(truth[n], float)))
           * scale_to_mm for n in common}
    return float(np.mean(list(per.values()))), per
