#!/usr/bin/env python3
"""The benchmark's peer: tfpose_reference.py's `bench` mode, unchanged, plus
this process's peak RSS (VmHWM; one `PEAK_RSS_KB n` line on stderr).

`perception-server bench` runs it from the reference venv (docs/pose.md):

  .cache/tfpose-ref-venv/bin/python perception-server/tools/bench_peer.py bench --iterations 5 IMG...
"""

import resource
import runpy
import sys
from pathlib import Path

TOOL = Path(__file__).with_name("tfpose_reference.py")

if __name__ == "__main__":
    sys.argv = [str(TOOL)] + sys.argv[1:]
    try:
        runpy.run_path(str(TOOL), run_name="__main__")
    finally:
        # VmHWM, not ru_maxrss: Linux keeps ru_maxrss across execve, so a
        # child of the bench would report the bench's own peak.
        peak = None
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                peak = int(line.split()[1])
        if peak is None:
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(f"PEAK_RSS_KB {peak}", file=sys.stderr, flush=True)
