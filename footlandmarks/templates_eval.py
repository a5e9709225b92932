"""Several templates on footbench: does picking the best fit help, and does the spread tell error?

    python -m footlandmarks.templates_eval ../shared/footbench/standard --extra DIR [--templates N]

Templates: the suite's own 5k template plus the mesh-form cases of another
footbench suite DIR (exact landmarks; make one with a different seed, e.g.
`python ../shared/footbench/make_footbench.py --out /tmp/fb-templates --suite standard
--seed 99 --cases 12`, so no evaluated case is a template). Prints the mean error
with the suite template alone, with each template, with the best fit, with the
per-landmark median of all templates, and with an oracle that knew the best
template; and the Spearman rank correlation between each landmark's spread
across templates and its actual error, over all cases and landmarks.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .core import Options
from .core.landmarks import landmark_error
from .core.templates import Template, predict_with_templates
from .progress import Progress
from .suite import iter_cases, load_case, load_index, source_template


def load_templates(suite_dir: str, extra_dir: str, n_extra: int) -> list[Template]:
    m, lm = source_template(suite_dir, "5k")
    out = [Template("suite_template", m.vertices, lm, m.faces)]
    extra = [c for c in load_index(extra_dir) if c["form"] == "mesh" and c["side"] == "left"]
    for c in extra[:n_extra]:
        mm, truth, _ = load_case(extra_dir, c["id"])
        out.append(Template("extra_" + c["id"], mm.vertices, truth["landmarks"], mm.faces))
    return out


def evaluate(suite_dir, templates, n_cases=None, options=None, progress=True):
    per = {}
    spreads, errs = [], []
    bar = Progress(len(load_index(suite_dir, n_cases)), enabled=progress)
    for cid, m, truth, to_mm in iter_cases(suite_dir, n_cases):
        multi = predict_with_templates(templates, m.vertices, target_faces=m.faces, options=options)
        e = {name: landmark_error(r.landmarks, truth["landmarks"], to_mm)[0]
             for name, r in multi.results.items()}
        best_err, per_lm = landmark_error(multi.best.landmarks, truth["landmarks"], to_mm)
        cons = landmark_error(multi.consensus, truth["landmarks"], to_mm)[0]
        for n, s in multi.spread.items():
            spreads.append(s * to_mm)
            errs.append(per_lm[n])
        per[cid] = {"per_template": e, "chosen": multi.chosen, "chosen_mm": best_err,
                    "consensus_mm": cons, "oracle_mm": min(e.values()),
                    "fit_quality": multi.fit_quality}
        bar.step(cid)
    bar.close()
    from scipy.stats import spearmanr
    rho = float(spearmanr(spreads, errs).correlation)
    names = [t.name for t in templates]
    summary = {
        "templates": {n: float(np.mean([p["per_template"][n] for p in per.values()])) for n in names},
        "suite_template_only": float(np.mean([p["per_template"]["suite_template"] for p in per.values()])),
        "best_fit": float(np.mean([p["chosen_mm"] for p in per.values()])),
        "consensus": float(np.mean([p["consensus_mm"] for p in per.values()])),
        "oracle": float(np.mean([p["oracle_mm"] for p in per.values()])),
        "spearman_spread_vs_error": rho, "n_pairs": len(errs),
        "chosen_counts": {n: sum(p["chosen"] == n for p in per.values()) for n in names},
    }
    return summary, per


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m footlandmarks.templates_eval", description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--extra", required=True, help="footbench suite whose mesh cases serve as extra templates")
    ap.add_argument("--templates", type=int, default=3, help="extra templates to use")
    ap.add_argument("--cases", type=int)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    templates = load_templates(a.suite, a.extra, a.templates)
    summary, per = evaluate(a.suite, templates, a.cases, Options())
    print("mean landmark error, mm")
    for n, v in summary["templates"].items():
        print(f"  template {n:22s} {v:6.2f}   chosen {summary['chosen_counts'][n]}x")
    print(f"  best fit (chosen per case)      {summary['best_fit']:6.2f}")
    print(f"  per-landmark median of all      {summary['consensus']:6.2f}")
    print(f"  oracle (best template per case) {summary['oracle']:6.2f}")
    print(f"spread vs error, Spearman rank correlation over {summary['n_pairs']} case-landmarks: "
          f"{summary['spearman_spread_vs_error']:.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"summary": summary, "cases": per}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
