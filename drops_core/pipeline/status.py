"""What ``drops status`` reports per stage: :class:`StageStatus` (cached / stale / missing, why, its folder), and why
a stage is stale, from the key ingredients its last manifest recorded and the current ones."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

MAX_LISTED_FILES = 8  # `drops status` names at most this many changed code files per stage


@dataclass
class StageStatus:
    stage: str
    state: str  # "cached" | "stale" | "missing"
    key: str
    reasons: list[str] = field(default_factory=list)
    folder: Path | None = None
    info: dict = field(default_factory=dict)

    def as_dict(self):
        return {
            "stage": self.stage,
            "state": self.state,
            "key": self.key,
            "reasons": self.reasons,
            "folder": None if self.folder is None else str(self.folder),
            "info": self.info,
        }


def why_changed(last: dict, cur: dict) -> list[str]:
    """Why a stage is stale: what differs between the key ingredients ``last`` recorded in its last manifest and the
    current ones ``cur`` (params, code files, inputs, scene, param-named files, environment)."""
    reasons = []
    for k, v in _diff(last.get("params", {}), cur["params"]):
        reasons.append(f"param {k}: {v}")
    if "env" not in last:  # made before keys held the environment and AST digests: every code digest differs
        reasons.append("made under the previous cache-key scheme (code by bytes, no environment); rebuilt once")
        return reasons
    old_code, new_code = last.get("code", {}), cur["code"]
    changed = [f for f in sorted(set(old_code) | set(new_code)) if old_code.get(f) != new_code.get(f)]
    reasons += [f"code changed: {f}" for f in changed[:MAX_LISTED_FILES]]
    if len(changed) > MAX_LISTED_FILES:
        reasons.append(f"code changed: … and {len(changed) - MAX_LISTED_FILES} more file(s)")
    for d, k in cur["inputs"].items():
        if last.get("inputs", {}).get(d) != k:
            reasons.append(f"input '{d}' changed")
    if last.get("scene") != cur["scene"]:
        reasons.append("scene files changed")
    for k, v in _diff(last.get("files", {}), cur["files"]):
        reasons.append(f"file named by param {k} changed ({v.split(' -> ')[0][:14]}… -> {v.split(' -> ')[1][:14]}…)")
    for k, v in _diff(last.get("env", {}), cur["env"]):
        reasons.append(f"environment {k}: {v}")
    if not reasons:
        reasons.append("artifact missing or incomplete (interrupted run, removed or altered)")
    return reasons


def _diff(old, new, prefix=""):
    """[(dotted key, "old -> new")] between two nested param dicts."""
    out = []
    for k in sorted(set(old) | set(new), key=str):
        a, b = old.get(k, "<absent>"), new.get(k, "<absent>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append((f"{prefix}{k}", f"{a!r} -> {b!r}"))
    return out
