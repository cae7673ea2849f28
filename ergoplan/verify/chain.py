"""A plan chain checked as a whole (`ergoplan verify NEW --chain`): a continuation plan, every plan it
continues and the logs each link continues from, against the job.

    find_chain(folder, opened, named=()) -> (Link, ...)      root first, NEW last
    chain_checks(links, last_logs, thresholds) -> [Check]

Each parent is found by its plan id (the child's `parent_plan_id`) and the logs it was continued from by
their SHA-256 (the child's `continues_logs`), among the folders named with `--link`, the folders beside
the child and, for a plan inside a run folder (`<plan>.run/continuation-<n>.plan`), the run's own plan
beside the run folder. A parent or logs not found, a log that changed since the replan or that a robot
logged under another plan, or a named folder that is no link of the chain, is an InputError (exit 2).

Checks, each prefixed `chain.`:
- chain.links: every parent folder intact (its integrity checks pass) and of the same job, target and
  safe region as the last link;
- chain.safety.dimples: every dimple of the union (those placed under the earlier links, as logged, and
  the last link's, as built with --as-built, else as planned) >= min_safe_margin_mm inside the region;
- chain.safety.tool-path: the same of every link's planned tool path and the logged paths;
- chain.dimples: the union's dimples over the root plan's planned ones (reported);
- chain.coverage.dimple-metric: the union's ergodic metric vs the target <= max_ergodic_metric;
- chain.coverage.tv-distance: its smoothed density vs the target's <= max_tv_distance;
- chain.metric-ratio: the union's metric over the root plan's planned dimples' (the job planned in one
  go, uninterrupted) <= max_as_built_ratio.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..ergodic import FourierBasis, coefficient_sums, density_coefficients, ergodic_metric
from ..errors import InputError
from ..plan import sha256
from .asbuilt import RobotLog, read_logs
from .coverage import feature_sigma_mm, smoothed_densities, tv_distance
from .integrity import OpenedPlan, open_plan
from .model import Check, Where, gate, info, skip
from .motion import Motion
from .safety import RegionDistance, dimple_safety, path_safety

PREFIX = "chain."
RUN_SUFFIX = ".run"                 # ergoplan.link.supervisor.run_folder's (kept here: no import for a constant)


@dataclass(frozen=True)
class Link:
    """One plan of the chain, and the logs the next plan continues from (none for the last link)."""

    opened: OpenedPlan
    logs_folder: Path | None = None
    logs: dict[int, RobotLog] | None = None

    @property
    def plan_id(self) -> str:
        return self.opened.manifest.plan_id

    def to_dict(self) -> dict:
        m = self.opened.manifest
        return {"plan": str(self.opened.folder), "plan_id": m.plan_id, "parent_plan_id": m.extra.get("parent_plan_id"),
                "logs": None if self.logs_folder is None else str(self.logs_folder)}


def _sha256(path: Path) -> str:
    return sha256(path.read_bytes())


def _manifest_document(folder: Path) -> dict:
    """A folder's manifest.json as a dict ({} without a readable one: verify's integrity checks say why)."""
    try:
        document = json.loads((Path(folder) / "manifest.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return document if isinstance(document, dict) else {}


def _plan_id_of(folder: Path) -> str | None:
    """The plan id a folder's manifest.json states (None: no readable manifest)."""
    return _manifest_document(folder).get("plan_id")


def is_continuation(folder: Path) -> bool:
    """Whether the plan folder's manifest names a parent plan (a continuation, `ergoplan replan`)."""
    return bool(_manifest_document(folder).get("parent_plan_id"))


def _beside(folder: Path) -> list[Path]:
    """The folders beside `folder` and, for a plan inside a run folder, the run's plan beside that."""
    folder = folder.resolve()
    parent = folder.parent
    out = sorted(p for p in parent.iterdir() if p.is_dir() and p != folder) if parent.is_dir() else []
    if parent.name.endswith(RUN_SUFFIX):
        out.append(parent.with_name(parent.name[:-len(RUN_SUFFIX)]))
    return out


def _find_plan(plan_id: str, child: Path, named: list[Path]) -> Path:
    for folder in named + _beside(child):
        if folder.is_dir() and _plan_id_of(folder) == plan_id:
            return folder
    raise InputError(f"{child}: the plan it continues ({plan_id}) is not beside it; name its folder with --link")


def _find_logs(entries: list[dict], child: Path, parent: Path, named: list[Path]) -> Path:
    """The folder holding every log of `entries` ({robot, file, sha256}) byte for byte."""
    changed = None
    for folder in named + _beside(child) + _beside(parent):
        if not folder.is_dir() or not all((folder / e["file"]).is_file() for e in entries):
            continue
        differing = [e for e in entries if _sha256(folder / e["file"]) != e["sha256"]]
        if not differing:
            return folder
        changed = changed or (folder / differing[0]["file"], differing[0]["sha256"])
    if changed is not None:
        path, want = changed
        raise InputError(f"{path}: not the log {child} continues from (SHA-256 {_sha256(path)[:12]}, "
                         f"it continues from {want[:12]}): the log changed since the replan")
    files = ", ".join(e["file"] for e in entries)
    raise InputError(f"{child}: the logs it continues from ({files}) are not beside it; name their folder "
                     "with --link")


def _continued_logs(folder: Path, entries: list[dict], parent: OpenedPlan) -> dict[int, RobotLog]:
    """The logs of `entries` read from `folder`, each checked to be its robot's under the parent plan."""
    logs = read_logs(folder)
    binaries = {e.id: e.files["binary"].sha256 for e in parent.manifest.robots}
    out = {}
    for e in entries:
        rid = int(e["robot"])
        log = logs.get(rid)
        if log is None or Path(log.source).name != e["file"]:
            raise InputError(f"{folder / e['file']}: not robot {rid}'s log")
        if rid not in binaries:
            raise InputError(f"{log.source}: robot {rid} is not in plan {parent.manifest.plan_id}, which the "
                             "next link continues")
        if log.plan_sha256 is not None and log.plan_sha256 != binaries[rid]:
            raise InputError(f"{log.source}: robot {rid} logged another plan than {parent.manifest.plan_id}, which "
                             "the next link continues")
        out[rid] = log
    return out


def find_chain(folder: Path, opened: OpenedPlan, named=()) -> tuple[Link, ...]:
    """Every link from the root plan to the continuation plan `opened` (at `folder`). named: folders the
    user gave (plan or log folders of the chain), searched first; one that is no link is an InputError."""
    folder, named = Path(folder), [Path(p) for p in named]
    for p in named:
        if not p.is_dir():
            raise InputError(f"--link {p}: no such folder")
    manifest = opened.manifest
    if manifest.extra.get("parent_plan_id") is None:
        raise InputError(f"{folder}: not a continuation plan (no parent_plan_id): --chain checks the plans a "
                         "continuation continues")
    links = [Link(opened)]
    used = {folder.resolve()}
    child_folder, child = folder, manifest
    while child.extra.get("parent_plan_id"):
        parent_id = child.extra["parent_plan_id"]
        if any(link.plan_id == parent_id for link in links):
            raise InputError(f"{child_folder}: the chain loops back to plan {parent_id}")
        parent_folder = _find_plan(parent_id, child_folder, named)
        parent = open_plan(parent_folder)
        if not parent.usable:
            bad = ", ".join(c.name for c in parent.checks if not c.passed)
            raise InputError(f"{parent_folder}: plan {parent_id}, which {child_folder} continues, cannot be read ({bad})")
        entries = list(child.extra.get("continues_logs") or [])
        logs_folder = _find_logs(entries, child_folder, parent_folder, named) if entries else None
        logs = _continued_logs(logs_folder, entries, parent) if entries else {}
        links.insert(0, Link(parent, logs_folder, logs))
        used |= {parent_folder.resolve()} | ({logs_folder.resolve()} if logs_folder else set())
        child_folder, child = parent_folder, parent.manifest
    stray = [p for p in named if p.resolve() not in used]
    if stray:
        ids = " -> ".join(link.plan_id for link in links)
        raise InputError(f"--link {stray[0]}: not a plan or log folder of this chain ({ids})")
    return tuple(links)


# ---------------------------------------------------------------- checks

def _logged_motions(logs: dict[int, RobotLog], offset_mm) -> list[Motion]:
    return [Motion.from_log(rid, log.poses[:, 0] / 1000.0, log.poses[:, 1:4], offset_mm)
            for rid, log in sorted(logs.items()) if len(log.poses) >= 2]


def _planned_motions(opened: OpenedPlan) -> list[Motion]:
    return [Motion.from_records(r.robot_id, r.records, opened.step_ms, opened.manifest.robot_model.offset_mm)
            for r in opened.robots]


def _worst(name: str, labelled: list[tuple[str, Check]], margin_mm: float) -> Check:
    """One gate over several safety checks of the same kind (labelled by where they come from): the worst."""
    ran = [(label, c) for label, c in labelled if c.figure is not None]
    if not ran:
        return skip(name, "nothing to check")
    label, worst = min(ran, key=lambda lc: lc[1].figure)
    items = tuple(_labelled(w, lab) for lab, c in ran if not c.passed for w in c.items)
    detail = f"{len(ran)} sets ({', '.join(lab for lab, _ in ran)}); worst {label}: {worst.detail}"
    where = None if worst.where is None else _labelled(worst.where, label)
    return gate(name, worst.figure, ">=", margin_mm, "mm", detail, where, items)


def _labelled(w: Where, label: str) -> Where:
    return Where(w.robots, w.t_s, w.x_mm, w.y_mm, w.value, w.file, f"{label}: {w.note}" if w.note else label)


def _links_check(links: tuple[Link, ...]) -> Check:
    last = links[-1].opened.manifest
    problems = []
    for link in links[:-1]:
        m = link.opened.manifest
        where = str(link.opened.folder)
        problems += [Where(file=where, note=f"{c.name} failed: {c.detail}") for c in link.opened.checks if not c.passed]
        for what, mine, theirs in (("job", m.job.hash, last.job.hash), ("target", m.target.sha256, last.target.sha256),
                                   ("safe region", m.safe_region, last.safe_region)):
            if mine != theirs:
                problems.append(Where(file=where, note=f"another {what} than the last link's"))
    chain = " -> ".join(f"{link.plan_id} ({link.opened.folder.name})" for link in links)
    continued = sum(len(link.logs or {}) for link in links)
    detail = (f"{len(links)} plans {chain}; {continued} logs continued from, each its SHA-256" if not problems else
              f"{len(problems)} problems: " + "; ".join(w.describe() for w in problems[:4]))
    return gate(PREFIX + "links", float(len(problems)), "<=", 0.0, "problems", detail, None, tuple(problems))


def union_dimples(links: tuple[Link, ...], last_logs: dict[int, RobotLog] | None) -> list[tuple[str, dict]]:
    """[(label, {robot: (D, 3) [t_ms, x_mm, y_mm]})]: what each earlier link placed (its logs) and the last
    link's dimples (as built from last_logs, else as planned)."""
    out = [(f"placed under {link.plan_id}", {rid: log.dimples for rid, log in link.logs.items()})
           for link in links[:-1]]
    last = links[-1]
    if last_logs is not None:
        out.append((f"placed under {last.plan_id}", {rid: log.dimples for rid, log in last_logs.items()}))
    else:
        out.append((f"planned by {last.plan_id}", {r.robot_id: r.dimples for r in last.opened.robots}))
    return out


def chain_checks(links: tuple[Link, ...], last_logs: dict[int, RobotLog] | None, thresholds) -> list[Check]:
    """The chain.* checks of a chain (find_chain) whose last link ran as `last_logs` (None: as planned)."""
    root, last = links[0].opened, links[-1].opened
    m = last.manifest
    W, H, region = m.width_mm, m.height_mm, root.manifest.region
    sd, margin = RegionDistance(region), thresholds.min_safe_margin_mm
    offset = m.robot_model.offset_mm
    checks = [_links_check(links)]

    sets = union_dimples(links, last_logs)
    checks.append(_worst(PREFIX + "safety.dimples",
                         [(label, dimple_safety(d, sd, margin)) for label, d in sets], margin))
    paths = [(f"planned by {link.plan_id}", _planned_motions(link.opened)) for link in links]
    paths += [(f"logged under {link.plan_id}", _logged_motions(link.logs, offset)) for link in links[:-1]]
    if last_logs is not None:
        paths.append((f"logged under {last.manifest.plan_id}", _logged_motions(last_logs, offset)))
    checks.append(_worst(PREFIX + "safety.tool-path",
                         [(label, path_safety(ms, sd, margin, "tool-path", "to the safe region's boundary"))
                          for label, ms in paths], margin))

    xy = np.concatenate([d[:, 1:3] for _, per in sets for d in per.values()] + [np.zeros((0, 2))])
    counts = "; ".join(f"{sum(len(d) for d in per.values())} {label}" for label, per in sets)
    root_xy = np.concatenate([r.dimples[:, 1:3] for r in root.robots] + [np.zeros((0, 2))])
    checks.append(info(PREFIX + "dimples", len(xy) / len(root_xy) if len(root_xy) else None, "fraction",
                       f"{len(xy)} dimples in all ({counts}); the root plan {root.manifest.plan_id} planned "
                       f"{len(root_xy)}", reference=1.0))
    basis = FourierBasis(m.fourier_terms, W, H)
    phi_k = density_coefficients(last.target, basis)
    metric = ergodic_metric(coefficient_sums(xy, basis) / len(xy), phi_k, basis) if len(xy) else None
    checks.append(gate(PREFIX + "coverage.dimple-metric", metric, "<=", thresholds.max_ergodic_metric, "",
                       f"{len(xy)} dimples of the whole chain vs the target, K = {basis.K} (pinned convention)"))
    sigma = feature_sigma_mm(W, H, basis.K, thresholds.feature_mm)
    t_s, d_s = smoothed_densities(last.target, xy, W, H, sigma)
    checks.append(gate(PREFIX + "coverage.tv-distance", tv_distance(t_s, d_s) if len(xy) else 1.0, "<=",
                       thresholds.max_tv_distance, "",
                       f"the whole chain's dimple density vs the target, both smoothed with a Gaussian of sigma "
                       f"{sigma[0]:.1f} x {sigma[1]:.1f} mm"))
    reference = (ergodic_metric(coefficient_sums(root_xy, basis) / len(root_xy), phi_k, basis)
                 if len(root_xy) else None)
    if metric is None or not reference:
        checks.append(gate(PREFIX + "metric-ratio", None, "<=", thresholds.max_as_built_ratio, "x",
                           "no dimples in the chain or in the root plan: no ratio"))
    else:
        checks.append(gate(PREFIX + "metric-ratio", metric / reference, "<=", thresholds.max_as_built_ratio, "x",
                           f"the whole chain's dimple metric {metric:.3g} vs the root plan's planned "
                           f"{reference:.3g} (the job planned in one go)"))
    return checks
