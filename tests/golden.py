"""Digests of the plans the shipped jobs compile to (short durations), kept in tests/data so a refactor
that changes a single byte of a plan is caught. Regenerate on purpose only, after a change meant to alter
plans: `python tests/golden.py --write`."""

import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DIGESTS = Path(__file__).resolve().parent / "data" / "plan_digests.json"
SHIPPED = ("club", "dog", "gradient", "hull-panel")
CASES = [(job, method, 8) for job in SHIPPED for method in ("ergodic", "smc")]
CASES += [(job, "raster", 30) for job in ("club", "dog", "gradient")]
CASES += [(job, "stipple", 8) for job in ("gradient", "hull-panel")]


def case_name(job: str, method: str) -> str:
    return f"{job}-{method}"


def compile_digests(job: str, method: str, duration_s: float, workdir: Path, cli) -> dict[str, str]:
    """sha256 of every file but build.json (which names the software's versions) in the plan folder
    `ergoplan compile` writes for a shipped job, a method and a duration (raster needs long enough to
    cover its rows; hull-panel's path never fits)."""
    out = workdir / f"{case_name(job, method)}.plan"
    result = cli("compile", ROOT / "jobs" / f"{job}.yaml", "-o", out, "--method", method,
                 "--duration", str(duration_s), "--quiet", "--no-verify")
    if result.code != 0:
        raise RuntimeError(f"compile {job} --method {method} failed: {result.err}")
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.iterdir()) if p.is_file() and p.name != "build.json"}


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from clirunner import run_cli

    with tempfile.TemporaryDirectory() as tmp:
        digests = {case_name(j, m): compile_digests(j, m, d, Path(tmp), run_cli) for j, m, d in CASES}
    text = json.dumps(digests, indent=1, sort_keys=True) + "\n"
    if "--write" in argv:
        DIGESTS.write_text(text)
        print(f"wrote {DIGESTS}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
