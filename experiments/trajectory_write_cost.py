"""Cost of writing a trajectory as the run goes, on the bundled dam break (300 frames, 9967 steps).

Times every call into `TrajectoryWriter` (creation, appends with their flushes, close) inside
`simulate(out_dir=...)` and reports it as a share of that run; the same run without a file,
then written atomically at the end (`write_run`), is timed beside it for the paired ratio.
Usage: python experiments/trajectory_write_cost.py [REPEATS]
"""

import platform
import statistics
import sys
import tempfile
import time

import nnsph.io.trajectory as T
from nnsph.run import simulate, write_run
from nnsph.scene.config import load_scene

spent = [0.0]


def timed(fn):
    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t
    return wrapper


for name in ("__init__", "append", "close"):  # flush runs inside append and close
    setattr(T.TrajectoryWriter, name, timed(getattr(T.TrajectoryWriter, name)))


def main(repeats: int) -> None:
    scene = load_scene("dam_break")
    simulate(scene, frames=3, progress=False)  # compile
    shares, ratios = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            spent[0] = 0.0
            t = time.perf_counter()
            simulate(scene, progress=False, out_dir=d)
            inc = time.perf_counter() - t
            writer = spent[0]
            t = time.perf_counter()
            write_run(d + "/b", scene, simulate(scene, progress=False))
            mem = time.perf_counter() - t
        shares.append(100 * writer / inc)
        ratios.append(inc / mem)
        print(f"run with its file {inc:.2f} s, of which writing {writer:.3f} s ({shares[-1]:.2f} %); "
              f"run + atomic write at the end {mem:.2f} s", flush=True)
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor())
    print(f"{cpu}: writing {statistics.median(shares):.2f} % of the run (median of {repeats}), "
          f"paired ratio {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
