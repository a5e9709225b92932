"""A registration on a worker thread, so that Blender's window stays live while it runs.

Only core (numpy + scipy) runs on the thread: Blender's data is read before it starts and
written after it ends, on the main thread, because bpy is not thread-safe. numpy and
scipy's k-d trees release the GIL in their heavy loops, so the window keeps drawing.
Cancelling is cooperative: the registration reports progress between its stages and at
every ICP iteration, and the report raises Cancelled once cancel() was asked. No bpy here.
"""
from __future__ import annotations

import threading
import traceback


class Cancelled(Exception):
    """Raised on the worker at its next progress report after Job.cancel()."""


class Job:
    """work(progress) on a daemon thread; progress(fraction, stage) is what the core calls."""

    def __init__(self, work, stage: str = "starting", name: str = "footlandmarks"):
        self.fraction = 0.0
        self.stage = stage          # until the work's first report
        self.value = None           # what work returned
        self.error = None           # what it raised instead (Cancelled after a cancel)
        self.details = ""           # that exception's traceback, for the console
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(work,), name=name, daemon=True)
        self._thread.start()

    def _progress(self, fraction, stage) -> None:
        if self._cancel.is_set():
            raise Cancelled()
        self.fraction, self.stage = min(max(float(fraction), 0.0), 1.0), str(stage)

    def _run(self, work) -> None:
        try:
            self.value = work(self._progress)
        except BaseException as e:       # handed to the main thread, which reports it
            self.error = e
            self.details = traceback.format_exc()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def cancel(self) -> None:
        """Ask the work to stop at its next progress report; returns at once."""
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the work ends (or timeout seconds); True when it has."""
        self._thread.join(timeout)
        return self.done
