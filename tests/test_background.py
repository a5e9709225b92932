"""The worker-thread job the panel's Predict runs on (footlandmarks/background.py, no bpy):
a real registration gives the same answer there, an Esc stops it within an iteration, and
an error comes back to the main thread instead of vanishing with the thread."""
import numpy as np

from footlandmarks.background import Cancelled, Job
from footlandmarks.core import predict_landmarks
from footlandmarks.core.templates import Template, predict_with_templates
from tests.conftest import load_case

FAST = dict(iterations=4)


def test_a_registration_on_the_job_gives_the_direct_answer(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_004")
    direct = predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces, **FAST)
    seen = []

    def work(progress):
        def report(f, stage):
            progress(f, stage)
            seen.append(f)
        return predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces,
                                 progress=report, **FAST)

    job = Job(work)
    assert job.wait(120) and job.error is None, job.details
    for name in lm:
        np.testing.assert_array_equal(job.value.landmarks[name], direct.landmarks[name])
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) > 10    # stages and iterations
    assert (job.fraction, job.stage) == (1.0, "done")


def test_cancel_stops_a_registration_at_its_next_report(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_004")
    in_fit = []

    def work(progress):
        def report(f, stage):
            if stage == "non-rigid fit" and not in_fit:
                in_fit.append(f)
                job.cancel()             # as the Esc key does, from the main thread
            progress(f, stage)
        return predict_landmarks(V, lm, m.vertices, template_faces=F, target_faces=m.faces,
                                 progress=report, **FAST)

    job = Job(work)
    assert job.wait(120)
    assert isinstance(job.error, Cancelled) and job.value is None and job.cancelled
    assert in_fit and job.fraction < 0.25 and job.stage != "done"      # stopped where it was asked


def test_cancel_reaches_through_several_templates(template_2k, standard_dir):
    V, F, lm = template_2k
    m, _ = load_case(standard_dir, "case_004")
    templates = [Template("a", V, lm, F), Template("b", V * 1.02, lm, F)]
    stages = []

    def work(progress):
        def report(f, stage):
            stages.append((f, stage))
            if stage.startswith("b:"):
                job.cancel()
            progress(f, stage)
        return predict_with_templates(templates, m.vertices, target_faces=m.faces, progress=report)

    job = Job(work)
    assert job.wait(240) and isinstance(job.error, Cancelled)
    # each template's own stages, as a share of the whole run
    assert stages[0] == (0.0, "a: rigid alignment")
    assert any(s == "a: non-rigid fit" and 0.2 < f < 0.5 for f, s in stages)
    assert stages[-1][1].startswith("b:") and 0.5 <= stages[-1][0] < 0.6


def test_an_error_comes_back_with_its_traceback():
    def work(progress):
        progress(0.3, "rigid alignment")
        raise ValueError("the scan is empty")

    job = Job(work)
    assert job.wait(10)
    assert isinstance(job.error, ValueError) and "the scan is empty" in job.details
    assert job.value is None and (job.fraction, job.stage) == (0.3, "rigid alignment")
