"""Choose which field a run uses for one category when none is named: the PIPS-S
student where it is at least as accurate as the dense-trained teacher on validation
data, otherwise the teacher; written to ``RUN/<category>/field_choice.json`` (read by
``pipspose predict`` and ``eval synth`` without ``--student``, and shipped with the run
by ``scripts/export_pretrained.py``).

    python3 scripts/choose_field.py RUN VAL_DATA CATEGORY [--candidate student]

Both fields are scored by the full estimator on every test_* split of VAL_DATA
(generate it with another ``--seed`` than the test data), each with its own settings
(``estimator.json``). Ties go to the student (fewer query points at the same accuracy).
Run with ``OMP_NUM_THREADS=1`` on a shared machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pipspose.pretrained import FIELD_CHOICE
from pipspose.runs.evaluate import evaluate_synth
from pipspose.utils.atomic import atomic_write_json

KEYS = ("acc_5deg5cm", "rot_err_median_deg", "trans_err_median_cm", "num_queries")


def decide(student: dict[str, Any], teacher: dict[str, Any], name: str, data: str) -> dict:
    """The choice record from the two validation summaries.

    >>> r = decide({"acc_5deg5cm": 0.5}, {"acc_5deg5cm": 0.55}, "student", "D1")
    >>> r["field"], r["reason"]
    ('teacher', 'validation (D1, all test_* splits) 5deg5cm: teacher 0.55 > PIPS-S student 0.5')
    """
    s, t = float(student["acc_5deg5cm"]), float(teacher["acc_5deg5cm"])
    ok = s >= t
    reason = (
        f"validation ({data}, all test_* splits) 5deg5cm: "
        + (f"PIPS-S student {s:.3g} >= teacher {t:.3g}" if ok else f"teacher {t:.3g} > PIPS-S student {s:.3g}")
    )  # fmt: skip
    return {
        "field": name if ok else "teacher",
        "reason": reason,
        "rule": "the PIPS-S student when its validation 5deg5cm >= the teacher's",
        "validation": {name: {k: student.get(k) for k in KEYS},
                       "teacher": {k: teacher.get(k) for k in KEYS}},
        "data": data,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path, help="validation dataset root")
    ap.add_argument("category")
    ap.add_argument("--candidate", default="student", help="the PIPS-S student's folder")
    args = ap.parse_args(argv)
    summ = {
        f: evaluate_synth(args.run, args.data, f, [args.category], bounds=False)
        for f in (args.candidate, "teacher")
    }
    rec = decide(summ[args.candidate], summ["teacher"], args.candidate, str(args.data))
    path = args.run / args.category / FIELD_CHOICE
    atomic_write_json(path, rec)
    print(f"{args.category}: {rec['field']} ({rec['reason']}) -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
