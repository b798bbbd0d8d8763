"""Where each test file lives (issue 27: tests/ mirrors drops_core), applied with `git mv` so history follows.

    .venv/bin/python tools/tests_layout.py    # moves what is still flat in tests/, then fixes helper imports and paths

Re-runnable: a file already in its folder is left alone; a new flat tests/test_*.py not in MAP is reported (add it to
MAP under the folder of the drops_core package or module it is about). Shared helpers live in tests/helpers/ and are
imported as `tests.helpers.<module>`; fixtures stay in tests/conftest.py (helpers in it: `from tests.conftest import`).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"

HELPERS = ["toy_dynamic", "prescan_synthetic", "hostile", "gltf_read", "blender_check"]

MAP = {
    "architecture": ["test_architecture"],
    "batch": ["test_batch", "test_batch_slurm", "test_batch_units"],
    "bounds": ["test_bad_inputs"],
    "canonical": [
        "test_canonical_colors",
        "test_canonical_dedup",
        "test_canonical_scale_opacity",
        "test_canonical_stages",
        "test_canonical_steps",
        "test_canonical_stereo",
    ],
    "canonical_grids": ["test_canonical_grids"],
    "cli": ["test_cli_help", "test_cli_layout"],
    "datasets": [
        "test_datasets_meshseq",
        "test_datasets_panoptic",
        "test_datasets_posed",
        "test_datasets_urdf",
        "test_datasets_video",
    ],
    "e2e": ["test_end_to_end", "test_scaling_bench"],
    "evaluation": ["test_evaluate_stage"],
    "export": ["test_export", "test_export_interrupt", "test_export_tapvid3d"],
    "formats": ["test_formats_trajectories", "test_formats_virtual_views"],
    "gaussians": ["test_gaussians"],
    "inthewild": ["test_inthewild_e2e", "test_inthewild_pnp"],
    "io": ["test_io", "test_disk_mounts", "test_publish"],
    "mesh": [
        "test_animated_mesh",
        "test_animated_prescan",
        "test_animated_stale",
        "test_blender",
        "test_mesh_consistent_depths",
    ],
    "metrics": ["test_metrics_image", "test_metrics_learned", "test_metrics_tracking"],
    "motion": [
        "test_motion_coupling",
        "test_motion_fast_paths",
        "test_motion_fit",
        "test_motion_losses",
        "test_motion_models",
        "test_motion_query_frames",
        "test_motion_rigid",
        "test_motion_trainer",
    ],
    "novel_view": ["test_render_cli"],
    "pipeline": [
        "test_pipeline",
        "test_params",
        "test_progress",
        "test_cache_keys",
        "test_gc_safety",
        "test_key_inputs",
        "test_store_concurrency",
        "test_store_faults",
        "test_store_hostile",
    ],
    "preprocess": [
        "test_preprocess_adapters",
        "test_preprocess_cameras",
        "test_preprocess_depth",
        "test_preprocess_flow",
        "test_preprocess_formats",
        "test_preprocess_metrics",
        "test_preprocess_stages",
        "test_preprocess_tracks_depth",
        "test_tracks_through_clip",
        "test_small_hostile",
    ],
    "prescan": ["test_prescan_densify", "test_prescan_fit", "test_prescan_init", "test_prescan_ply"],
    "quaternion": ["test_quaternion"],
    "render": ["test_rasterizer", "test_gsplat_backend", "test_gpu_check"],
    "scene": ["test_demo_scene", "test_scene_validate"],
    "suites": ["test_bench"],
    "viewer": ["test_viewer", "test_viewer_browser"],
}
TEXT = {".py", ".md", ".toml", ".sh", ".yaml", ".cfg", ".txt", ""}  # files whose test paths are rewritten
FOLDER = {name: folder for folder, names in MAP.items() for name in names} | {h: "helpers" for h in HELPERS}


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def move() -> set[Path]:
    moved = set()
    for name, folder in sorted(FOLDER.items()):
        src, dst = TESTS / f"{name}.py", TESTS / folder / f"{name}.py"
        if src.exists():
            dst.parent.mkdir(exist_ok=True)
            git("mv", str(src.relative_to(ROOT)), str(dst.relative_to(ROOT)))
            moved.add(dst)
    for d in [TESTS, *{TESTS / f for f in FOLDER.values()}]:  # packages: conftest is tests.conftest, no sys.path games
        init = d / "__init__.py"
        if not init.exists():
            init.write_text("")
            git("add", str(init.relative_to(ROOT)))
    for stray in sorted(TESTS.glob("test_*.py")):
        print(f"not in MAP, left in tests/: {stray.name}", file=sys.stderr)
    return moved


def rewrite(text: str, moved: bool) -> str:
    helpers = "|".join(HELPERS)
    text = re.sub(rf"\bfrom ({helpers}) import\b", r"from tests.helpers.\1 import", text)
    text = re.sub(rf"\bfrom tests\.({helpers}) import\b", r"from tests.helpers.\1 import", text)
    text = re.sub(r"\bfrom conftest import\b", "from tests.conftest import", text)
    if moved:  # moved just now: the repository root is one level further up
        text = text.replace("Path(__file__).resolve().parents[1]", "Path(__file__).resolve().parents[2]")
    return text


def paths(text: str) -> str:
    """tests/<name>.py -> tests/<folder>/<name>.py and tests.<name> -> tests.<folder>.<name> in any text."""
    for name, folder in FOLDER.items():
        text = re.sub(rf"\btests/{name}\.py\b", f"tests/{folder}/{name}.py", text)
        text = re.sub(rf"\btests\.{name}\b", f"tests.{folder}.{name}", text)
    return text


def fix(moved: set[Path]) -> None:
    for path in sorted(TESTS.rglob("*.py")):
        old = path.read_text()
        new = paths(rewrite(old, moved=path in moved))
        if new != old:
            path.write_text(new)
    for rel in git("ls-files").splitlines():
        p = ROOT / rel
        if rel.startswith("tests/") or rel == "tools/tests_layout.py" or p.suffix not in TEXT:
            continue
        if p.suffix == "" and p.name != "Makefile" and not rel.startswith(".ci/"):
            continue
        old = p.read_text()
        new = paths(old)
        if new != old:
            p.write_text(new)


if __name__ == "__main__":
    fix(move())
