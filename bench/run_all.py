"""Run every benchmark in bench/ and print its JSON (the figures docs/benchmarks.md records).

bench_map.py goes first: it simulates the orbit video and measures the map that the corner and tracking
benchmarks use."""

import pathlib
import subprocess
import sys

here = pathlib.Path(__file__).parent
scripts = sorted(here.glob("bench_*.py"), key=lambda p: (p.name != "bench_map.py", p.name))
for script in scripts:
    print(f"== {script.name}", flush=True)
    subprocess.run([sys.executable, str(script)], check=True)
