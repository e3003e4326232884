"""``python -m benchmarks [TOPIC ...] [--json FILE]``: run the benchmarks, print one table."""

import sys

from benchmarks.harness import main

sys.exit(main())
