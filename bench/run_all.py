"""Run every benchmark in bench/ and keep its JSON in outputs/bench/results/ (the figures docs/benchmarks.md
records).

bench_map.py goes first: it simulates the videos of every camera profile and measures the maps that the
corner and tracking benchmarks use.

    python bench/run_all.py [--only bench_map,bench_corners]
"""

import argparse
import pathlib
import subprocess
import sys
import time

here = pathlib.Path(__file__).parent
results = here.parent / "outputs" / "bench" / "results"
ap = argparse.ArgumentParser()
ap.add_argument("--only", help="comma-separated script names (without .py)")
args = ap.parse_args()
scripts = sorted(here.glob("bench_*.py"), key=lambda p: (p.name != "bench_map.py", p.name))
if args.only:
    scripts = [s for s in scripts if s.stem in args.only.split(",")]
results.mkdir(parents=True, exist_ok=True)
for script in scripts:
    print(f"== {script.name}", flush=True)
    t = time.perf_counter()
    subprocess.run([sys.executable, str(script), "--json", str(results / f"{script.stem}.json")], check=True,
                   stdout=subprocess.DEVNULL)
    print(f"   {time.perf_counter() - t:.0f} s -> {results / (script.stem + '.json')}", flush=True)
