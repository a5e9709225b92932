"""Time two checkouts of footlandmarks against each other on the same cases, interleaved.

The development VM's speed drifts by 10-25 % within an hour, so two bench runs
at different times compare the VM, not the code. This runs one worker process
per checkout, hands them the same case alternately (the order flips every
case), and reports each side's median seconds, the median of the per-case time
ratios (new / base) and the largest per-case error difference (0 to rounding
when a change should not alter results).

    git worktree add /tmp/base HEAD~3          # the code to compare against
    .venv/bin/python tools/paired_timing.py /tmp/base . --cases 40

Options: --suite DIR (default ../shared/footbench/standard), --resolution 5k,
--set option=value (applied to both sides, repeatable). Run nothing else on the
machine meanwhile: a busy core makes even a 150x150 Cholesky 100x slower.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
# footlandmarks.batch.shared_root's lookup, not imported: a worker imports footlandmarks from the
# checkout it times, and an import here first would have it time this one
DEFAULT_SUITE = os.path.join(os.environ.get("FOOTLANDMARKS_SHARED", os.path.join(HERE, "..", "..", "shared")),
                             "footbench", "standard")


def worker(checkout: str, suite: str, resolution: str, n_cases: int, settings: list) -> None:
    """Answer case indices read from stdin with one JSON line [error mm, seconds, stages]."""
    sys.path.insert(0, os.path.abspath(checkout))
    from footlandmarks import suite as fb
    from footlandmarks.bench import parse_overrides
    from footlandmarks.core import predict_landmarks
    from footlandmarks.core.landmarks import landmark_error
    overrides = parse_overrides(settings)       # this checkout's options
    template, landmarks = fb.source_template(suite, resolution)
    cases = list(fb.iter_cases(suite, n_cases))
    print("ready", flush=True)
    for line in sys.stdin:
        _, mesh, truth, to_mm = cases[int(line)]
        r = predict_landmarks(template.vertices, landmarks, mesh.vertices, template_faces=template.faces,
                              target_faces=mesh.faces, **overrides)
        err = landmark_error(r.landmarks, truth["landmarks"], to_mm)[0]
        print(json.dumps([err, r.seconds, r.stage_seconds]), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("base")
    ap.add_argument("new")
    ap.add_argument("--suite", default=DEFAULT_SUITE)
    ap.add_argument("--resolution", default="5k")
    ap.add_argument("--cases", type=int, default=40)
    ap.add_argument("--set", action="append", default=[], metavar="OPTION=VALUE")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a.worker, a.suite, a.resolution, a.cases, a.set)
        return 0
    sys.path.insert(0, os.path.join(HERE, ".."))
    from footlandmarks.bench import parse_overrides
    from footlandmarks.suite import load_index
    parse_overrides(a.set)                      # a bad --set fails here, not in a worker
    args = ["--suite", a.suite, "--resolution", a.resolution, "--cases", str(a.cases)]
    for s in a.set:
        args += ["--set", s]
    procs = [subprocess.Popen([sys.executable, os.path.abspath(__file__), a.base, a.new, "--worker", c, *args],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for c in (a.base, a.new)]
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            print("a worker failed to start", file=sys.stderr)
            return 1
    n = len(load_index(a.suite, a.cases))
    res = [[], []]
    for i in range(n):
        for k in ((0, 1) if i % 2 == 0 else (1, 0)):
            procs[k].stdin.write(f"{i}\n")
            procs[k].stdin.flush()
            res[k].append(json.loads(procs[k].stdout.readline()))
    for p in procs:
        p.stdin.close()
        p.wait()
    for name, r in zip((a.base, a.new), res):
        e, t = np.array([x[0] for x in r]), np.array([x[1] for x in r])
        stages = {s: round(float(np.median([x[2].get(s, 0.0) for x in r])), 3) for s in r[0][2]}
        print(f"{name}: error {e.mean():.3f} / {np.median(e):.3f} mm, {np.median(t):.3f} s median; {stages}")
    t0, t1 = (np.array([x[1] for x in r]) for r in res)
    diff = max(abs(x[0] - y[0]) for x, y in zip(*res))
    print(f"new / base: median per-case time ratio {np.median(t1 / t0):.3f}; "
          f"largest per-case error difference {diff:.2e} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
