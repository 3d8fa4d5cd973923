"""``python -m benchmarks``: run formtrack's benchmark suite and print the table."""

import sys

from formtrack.bench import main

sys.exit(main())
