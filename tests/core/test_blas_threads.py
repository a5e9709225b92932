"""The registration runs on one BLAS thread and gives the caller's thread counts back."""
import threading

import numpy as np
import pytest

from footlandmarks.core import InputError, predict_landmarks
from footlandmarks.core.blas_threads import blas_thread_counts, one_blas_thread

pytestmark = pytest.mark.skipif(not blas_thread_counts(), reason="no bundled OpenBLAS found")


def test_one_blas_thread_while_registering_and_the_count_back_after(template_2k, standard_dir):
    from tests.conftest import load_case
    V, F, lm = template_2k
    scan, _ = load_case(standard_dir, "case_010")
    X, FX = scan.vertices, scan.faces
    before = blas_thread_counts()
    seen = []
    predict_landmarks(V, lm, X, template_faces=F, target_faces=FX, coarse_iterations=2,
                      iterations=2, progress=lambda f, s: seen.append(blas_thread_counts()))
    assert seen and all(c == [1] * len(before) for c in seen)
    assert blas_thread_counts() == before
    with pytest.raises(InputError):                   # a failed fit gives them back too
        predict_landmarks(V, lm, np.full((10, 3), np.nan))
    assert blas_thread_counts() == before


def test_nested_and_concurrent_uses_restore_once_all_are_done():
    before = blas_thread_counts()
    inside, go = threading.Event(), threading.Event()

    def worker():
        with one_blas_thread():
            inside.set()
            go.wait(10)

    t = threading.Thread(target=worker)
    with one_blas_thread():
        t.start()
        inside.wait(10)
        with one_blas_thread():
            assert all(c == 1 for c in blas_thread_counts())
    assert all(c == 1 for c in blas_thread_counts())       # the worker is still inside
    go.set()
    t.join(10)
    assert blas_thread_counts() == before
