"""``python -m ssr.view TRIAL.mcap [...]``: a saved trial in the Rerun viewer (``ssr.viz.rerun``)."""
import sys

from ssr.viz.rerun import main

if __name__ == "__main__":
    sys.exit(main())
