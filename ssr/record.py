"""``python -m ssr.record info FILE`` / ``recover FILE [--out OUT]``: the record CLI (``ssr.records.cli``)."""
import sys

from ssr.records import main

if __name__ == "__main__":
    sys.exit(main())
