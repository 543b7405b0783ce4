"""The evaluation report (``human-limits-eval``): the networks against the oracle, in simulation and in IK.

Sections live in their own modules (accuracy, distance, gradients, verdicts, motion, ranges, timing);
``report`` runs them and writes the folder. BLAS is kept to one thread unless the caller chose otherwise:
the report's many small matrix products (IK steps, one-pose queries) are fastest so, and many times slower
with threaded BLAS on a machine whose cores are busy with other work. This only takes effect before numpy
is first imported.
What the report measures and why: docs/distance.md ("How well"); the report: docs/report/report.md.
"""

import os
import sys

if "numpy" not in sys.modules:
    for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_variable, "1")

from .report import main

__all__ = ["main"]
