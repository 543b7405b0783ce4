"""``python -m human_limits_ros.evaluation``: the same as ``human-limits-eval``."""

from . import main

raise SystemExit(main())
