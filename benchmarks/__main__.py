"""``python -m benchmarks``: the speed benchmark (:mod:`benchmarks.speed`)."""

from benchmarks.speed import main

raise SystemExit(main())
