"""``python -m ssr.bench world|spotq|ssr|topple|sweep|ab ...``: the benchmarks (``ssr.bench.cli``)."""
import sys

from ssr.bench.cli import main

sys.exit(main())
