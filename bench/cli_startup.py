"""How long `ergoplan --help` takes to start, and which heavy modules it loads.

    python3 bench/cli_startup.py                    # 15 runs of each command, this checkout
    python3 bench/cli_startup.py --runs 30 --repo ../other-checkout   # another checkout, for a before/after

Each command runs as `python -m ergoplan.cli.main ARGS` in a fresh interpreter in the checkout, with it
(and its firmware/) first on PYTHONPATH; the commands are interleaved run by run so that a change in this
shared machine's load falls on all of them alike. Prints per command the median and least wall time
and the median CPU time (user + system of the child: what it costs, whatever the machine's load),
beside two floors measured the same way: the bare interpreter (`python -c pass`) and typer's own
imports for a rich help page (`typer.main`, `typer.rich_utils`), which every typer CLI pays. Then,
from one more run of each command in-process, the heavy modules it left in sys.modules (the aim: none).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("cv2", "shapely", "casadi", "scipy", "numpy", "matplotlib", "jsonschema", "ergoplan.planners",
         "ergoplan.verify", "ergoplan.sim", "ergoplan.hub", "ergoplan.job", "ergoplan.plan", "ergoplan.pipeline")

COMMANDS = (("--help",), ("compile", "--help"), ("run", "--help"), ("hub", "--help"), ("--version",))

# Runs the CLI in-process and prints, after its own output, the heavy modules it imported.
PROBE = """
import json, sys
from ergoplan.cli.main import run
try:
    run(sys.argv[1:])
except SystemExit:
    pass
heavy = sorted(m for m in sys.modules if any(m == h or m.startswith(h + ".") for h in {heavy!r}))
print("HEAVY " + json.dumps(heavy))
"""


def heavy_modules(args: tuple[str, ...], repo: Path, env: dict) -> list[str]:
    """The heavy modules left in sys.modules after `ergoplan ARGS` ran in a fresh interpreter."""
    done = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *args], cwd=repo, env=env,
                          capture_output=True, text=True, check=False)
    line = next(line for line in done.stdout.splitlines() if line.startswith("HEAVY "))
    return json.loads(line[len("HEAVY "):])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=15, help="Runs of each command (default 15).")
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1],
                        help="The checkout to time (default: this one).")
    args = parser.parse_args()
    repo = args.repo.resolve()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), str(repo / "firmware")]),
           "COLUMNS": "100", "NO_COLOR": "1"}
    cases = {"python -c pass": [sys.executable, "-c", "pass"],
             "typer help imports": [sys.executable, "-c", "import typer.main, typer.rich_utils"]}
    cases.update({"ergoplan " + " ".join(a): [sys.executable, "-m", "ergoplan.cli.main", *a] for a in COMMANDS})
    times: dict[str, list[float]] = {name: [] for name in cases}
    cpu: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.runs):
        for name, command in cases.items():
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            subprocess.run(command, cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
            times[name].append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[name].append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{repo}: {args.runs} runs each, load average {load:.2f} on {os.cpu_count()} cores")
    print(f"{'command':28} {'median s':>9} {'least s':>8} {'CPU s':>6}  heavy modules loaded")
    for name, values in times.items():
        heavy = ""
        if name.startswith("ergoplan "):
            found = heavy_modules(tuple(name.split()[1:]), repo, env)
            roots = sorted({m.split(".")[0] if not m.startswith("ergoplan.") else ".".join(m.split(".")[:2])
                            for m in found})
            heavy = ", ".join(roots) if roots else "none"
        print(f"{name:28} {statistics.median(values):9.3f} {min(values):8.3f} {statistics.median(cpu[name]):6.3f}  "
              f"{heavy}")


if __name__ == "__main__":
    main()
