"""The measurement commands: the figure is written, and the accuracy table runs on real cases."""
import os

from footlandmarks import measure


def test_figure_is_written(tmp_path, standard_dir):
    out = tmp_path / "fig.png"
    src = os.path.join(standard_dir, "source")
    measure.draw_figure(str(out), os.path.join(src, "template_2k.ply"),
                        os.path.join(src, "template_landmarks.json"))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20000


def test_measurement_errors_on_two_cases(standard_dir):
    from footlandmarks.core import Options
    summary, rows = measure.measurement_errors(standard_dir, n_cases=2, resolution="2k",
                                               options=Options(iterations=4), progress=False)
    assert set(rows) == {"case_000", "case_001"}
    assert summary["foot_length"]["n"] == 2
    assert 220 < summary["foot_length"]["mean_true"] < 320          # mm
    assert summary["foot_length"]["mae"] < 15 and summary["ball_width"]["mae"] < 15
