"""Foot measurements on shapes whose dimensions are known exactly."""
import numpy as np
import pytest

from footlandmarks.core.measurements import NEEDS, foot_measurements, measurement_values

LX, LY, LZ = 0.26, 0.10, 0.07


def box_mesh(n=24):
    """A closed box [0, LX] x [0, LY] x [0, LZ] as a fine triangle mesh."""
    verts, faces = [], []
    def face(origin, du, dv):
        base = len(verts)
        for i in range(n + 1):
            for j in range(n + 1):
                verts.append(origin + du * i / n + dv * j / n)
        for i in range(n):
            for j in range(n):
                a = base + i * (n + 1) + j
                faces.extend([(a, a + n + 1, a + 1), (a + 1, a + n + 1, a + n + 2)])
    O = np.zeros(3)
    X, Y, Z = np.array([LX, 0, 0]), np.array([0, LY, 0]), np.array([0, 0, LZ])
    face(O, Y, X); face(Z, X, Y); face(O, X, Z); face(Y, Z, X); face(O, Z, Y); face(X, Y, Z)
    return np.array(verts), np.array(faces)


LM = {"heel": [0.0, 0.05, 0.03], "lower_heel": [0.01, 0.05, 0.0], "toe2_tip": [LX, 0.05, 0.02],
      "big_toe_tip": [LX, 0.02, 0.02], "toe5_tip": [0.22, 0.09, 0.02],
      "medial_extreme": [0.18, 0.0, 0.02], "lateral_extreme": [0.17, LY, 0.02],
      "arch1": [0.06, 0.0, 0.01], "arch2": [0.1, 0.0, 0.015], "arch3": [0.14, 0.0, 0.012]}
EXPECTED = {"foot_length": LX, "ball_width": LY, "ball_girth": 2 * (np.hypot(0.01, LY) + LZ),
            "heel_width": LY, "instep_height": LZ, "instep_girth": 2 * (LY + LZ),
            "arch_height": 0.015, "big_toe_angle": np.degrees(np.arctan2(0.02, 0.08))}


@pytest.mark.parametrize("form", ["mesh", "points"])
def test_box_foot_dimensions(form):
    V, F = box_mesh()
    if form == "points":
        rng = np.random.default_rng(0)
        F = None
        # dense, even surface samples
        V = np.vstack([V, V + rng.normal(scale=1e-4, size=V.shape)])
    got = measurement_values(foot_measurements(LM, V, F))
    for k, v in EXPECTED.items():
        exact = k in ("foot_length", "ball_width", "arch_height", "big_toe_angle")
        tol = (1e-9 if form == "mesh" else 5e-4) if exact else 0.004     # noise 0.1 mm; 4 mm on sections
        assert got[k] == pytest.approx(v, abs=tol * (100 if k == "big_toe_angle" else 1)), k


def test_measurements_scale_with_the_foot_and_ignore_pose():
    V, F = box_mesh()
    base = measurement_values(foot_measurements(LM, V, F))
    from footlandmarks.core.geometry import rotation_about
    R = rotation_about([0.3, -1.0, 0.5], 1.1)
    s, t = 1000.0, np.array([10.0, -3.0, 7.0])
    moved = {k: s * (np.array(v) @ R.T) + t for k, v in LM.items()}
    got = measurement_values(foot_measurements(moved, s * (V @ R.T) + t, F))
    for k, v in base.items():
        expect = v if k == "big_toe_angle" else s * v
        assert got[k] == pytest.approx(expect, rel=1e-6), k


def test_missing_landmarks_are_reported_not_guessed():
    V, F = box_mesh()
    partial = {k: v for k, v in LM.items() if not k.startswith("arch")}
    ms = foot_measurements(partial, V, F)
    assert ms["arch_height"].value is None and set(ms["arch_height"].missing) == {"arch1", "arch2", "arch3"}
    assert ms["foot_length"].value == pytest.approx(LX)
    no_frame = foot_measurements({"heel": LM["heel"]}, V, F)
    assert all(m.value is None for m in no_frame.values())
    assert set(no_frame) == set(NEEDS)


def test_template_measurements_are_plausible(template_5k):
    """The FIND template (metres): an adult foot about 26 cm long and 10 cm wide."""
    V, F, lm = template_5k
    got = measurement_values(foot_measurements(lm, V, F))
    assert 0.24 < got["foot_length"] < 0.28
    assert 0.08 < got["ball_width"] < 0.12
    assert 0.20 < got["ball_girth"] < 0.30
    assert 0.05 < got["heel_width"] < 0.08
    assert 0.04 < got["instep_height"] < 0.09
    assert -10 < got["big_toe_angle"] < 30
