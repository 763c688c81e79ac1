"""The benchmark of the generated C solver (``toolkit bench``), written to validation/results/bench.json.

    OMP_NUM_THREADS=1 python validation/bench.py [--repeats 5] [--no-python]
"""

import subprocess
import sys
from pathlib import Path

if __name__ == "__main__":
    out = Path(__file__).parent / "results" / "bench.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    sys.exit(subprocess.call([sys.executable, "-m", "toolkit.cli", "bench", "--out", str(out), *sys.argv[1:]]))
