"""Screenshot the Rerun viewer headless: ``python docs/rerun_screenshot.py VIEW.rrd OUT.png [--step K]``.

Made docs/fig5_rerun.png from ``python -m ssr.view results/cpu-v1/examples --save /tmp/ex.rrd``
(step 3). Needs a Vulkan adapter: on a machine without a GPU, Mesa's lavapipe
(``apt-get install mesa-vulkan-drivers``; WGPU_BACKEND=vulkan is set here). Uses rerun-sdk's
experimental ViewerClient (0.41): spawn a headless viewer, open the file, seek, save.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rrd")
    ap.add_argument("png")
    ap.add_argument("--step", type=int, default=0)
    ap.add_argument("--port", type=int, default=9911)
    args = ap.parse_args()
    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    from rerun.experimental import ViewerClient

    exe = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")
    viewer = ViewerClient.spawn(headless=True, port=args.port, hide_welcome_screen=True, executable_path=exe)
    try:
        viewer.open(str(Path(args.rrd).resolve()))
        for _ in range(120):
            if not viewer.get_state().loading:
                break
            time.sleep(0.5)
        time.sleep(2)
        viewer.set_time("step", sequence=args.step, play_state="paused")
        time.sleep(2)
        viewer.save_screenshot(str(Path(args.png).resolve()))
    finally:
        viewer.quit()
    print(args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
