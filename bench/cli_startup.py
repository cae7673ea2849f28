"""How long `ergoplan --help` takes to start, and which heavy modules it loads.

    python3 bench/cli_startup.py                    # 15 runs of each command, this checkout
    python3 bench/cli_startup.py --runs 30 --repo ../other-checkout   # another checkout, for a before/after

Each command runs as `python -m ergoplan.cli.main ARGS` in a fresh interpreter in the checkout, with it
(and its firmware/) first on PYTHONPATH; the commands are interleaved run by run so that a change in this
shared machine's load falls on all of them alike. Prints per command the median and least wall time
and the median CPU time (user + system of the child: what it costs, whatever the machine's load),
beside three floors measured the same way: the bare interpreter (`python -c pass`), typer's own import
(`typer`, what a plain help page needs) and typer's imports for a rich help page (`typer.main`,
`typer.rich_utils`), which every typer CLI pays on a terminal. The commands run with stdout on a pipe
(plain help); `ergoplan --help (terminal)` runs with it on a pseudo-terminal (typer's rich page). Then,
from one more run of each command in-process, the heavy modules it left in sys.modules (the aim: none).

Bytecode is cached (in a temporary PYTHONPYCACHEPREFIX, filled by one untimed run of each command), as
an installed ergoplan has it, even where PYTHONDONTWRITEBYTECODE is set; `--no-bytecode-cache` times
every run compiling the checkout's modules from source instead.
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HEAVY = ("cv2", "shapely", "casadi", "scipy", "numpy", "matplotlib", "jsonschema", "ergoplan.planners",
         "ergoplan.verify", "ergoplan.sim", "ergoplan.hub", "ergoplan.job", "ergoplan.job_model", "ergoplan.job_yaml",
         "ergoplan.job_schema", "ergoplan.job_build", "ergoplan.plan", "ergoplan.plan_writer", "ergoplan.pipeline",
         "ergofw.contract")

COMMANDS = (("--help",), ("compile", "--help"), ("run", "--help"), ("hub", "--help"), ("--version",))
TERMINAL = "ergoplan --help (terminal)"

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


def run_in_terminal(command: list[str], cwd: Path, env: dict) -> bytes:
    """Run a command with its stdout on a pseudo-terminal (what a user at a terminal gets); its output."""
    master, slave = pty.openpty()
    child = subprocess.Popen(command, cwd=cwd, env=env, stdout=slave, stderr=subprocess.DEVNULL)
    os.close(slave)
    out = bytearray()
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:          # EIO: the child closed its end
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    child.wait()
    return bytes(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=15, help="Runs of each command (default 15).")
    parser.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1],
                        help="The checkout to time (default: this one).")
    parser.add_argument("--no-bytecode-cache", action="store_true",
                        help="Compile the modules from source on every run (no .pyc written or read).")
    args = parser.parse_args()
    repo = args.repo.resolve()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), str(repo / "firmware")]),
           "COLUMNS": "100", "NO_COLOR": "1"}
    with tempfile.TemporaryDirectory(prefix="cli-startup-pyc-") as pycache:
        if args.no_bytecode_cache:
            env["PYTHONDONTWRITEBYTECODE"] = "1"
        else:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = pycache
        measure(repo, env, args.runs, "no bytecode cache" if args.no_bytecode_cache else "bytecode cached")


def measure(repo: Path, env: dict, runs: int, caching: str) -> None:
    """Time each command `runs` times, interleaved, and print the table."""
    cases = {"python -c pass": [sys.executable, "-c", "pass"],
             "typer imports": [sys.executable, "-c", "import typer"],
             "typer rich help imports": [sys.executable, "-c", "import typer.main, typer.rich_utils"]}
    cases.update({"ergoplan " + " ".join(a): [sys.executable, "-m", "ergoplan.cli.main", *a] for a in COMMANDS})
    cases[TERMINAL] = [sys.executable, "-m", "ergoplan.cli.main", "--help"]
    times: dict[str, list[float]] = {name: [] for name in cases}
    cpu: dict[str, list[float]] = {name: [] for name in cases}
    for warm_up in [True] + [False] * runs:
        for name, command in cases.items():
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            if name == TERMINAL:
                run_in_terminal(command, repo, env)
            else:
                subprocess.run(command, cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               check=False)
            if warm_up:            # fills the bytecode cache (and the disk cache): not timed
                continue
            times[name].append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[name].append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{repo}: {runs} runs each, {caching}, load average {load:.2f} on {os.cpu_count()} cores")
    print(f"{'command':28} {'median s':>9} {'least s':>8} {'CPU s':>6}  heavy modules loaded")
    for name, values in times.items():
        heavy = ""
        if name.startswith("ergoplan ") and name != TERMINAL:
            found = heavy_modules(tuple(name.split()[1:]), repo, env)
            roots = sorted({m.split(".")[0] if not m.startswith("ergoplan.") else ".".join(m.split(".")[:2])
                            for m in found})
            heavy = ", ".join(roots) if roots else "none"
        print(f"{name:28} {statistics.median(values):9.3f} {min(values):8.3f} {statistics.median(cpu[name]):6.3f}  "
              f"{heavy}")


if __name__ == "__main__":
    main()
