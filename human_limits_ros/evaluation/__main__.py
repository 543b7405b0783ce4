"""``python -m human_limits_ros.evaluation``: the same as ``human-limits-eval``.

The report: docs/report/report.md.
"""

from . import main

raise SystemExit(main())
