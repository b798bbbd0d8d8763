"""Prove that a refactor changes no number: compare artifacts file by file against a reference store.

CPU stages are deterministic, so the same inputs, params and thread count give byte-identical files.

  compare REF NEW --scene demo        every stage's last artifact in store NEW against the same stage in REF:
                                      one line per file (same / DIFFERS); JSON files that differ list the keys
                                      whose values differ, with wall-clock fields (``*seconds*``, ``*_s``) apart
  replay REF --scene demo --stage S   run stage S of the current code alone, on the inputs REF's last artifact of
                                      S was built from (its manifest's keys), into a temporary folder, and compare
                                      with that artifact

Exit 0 when every file is identical (JSON wall-clock fields aside), 1 otherwise. The reference is a copy of a
store taken before the change (``mkdir -p ../ref && cp -a artifacts/demo ../ref/demo``, then ``compare ../ref
artifacts``) so that later runs cannot touch it.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

WALL_CLOCK = ("second", "_s", "time", "created")


def _last(store: Path, scene: str, stage: str) -> Path:
    key = json.loads((store / scene / stage / "last.json").read_text())["key"]
    return store / scene / stage / key


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _files(folder: Path) -> dict[str, Path]:
    return {
        str(p.relative_to(folder)): p for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "manifest.json"
    }


def _json_diff(a, b, prefix=""):
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            out += _json_diff(a.get(k, "<absent>"), b.get(k, "<absent>"), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _is_wall_clock(dotted: str) -> bool:
    last = dotted.rsplit(".", 1)[-1]
    return any(w in last for w in WALL_CLOCK)


def compare_folders(ref: Path, new: Path, label: str) -> bool:
    """Print one line per file of ``ref`` / ``new``; True when all are identical (JSON wall-clock keys aside)."""
    ok = True
    rf, nf = _files(ref), _files(new)
    for rel in sorted(set(rf) | set(nf)):
        if rel not in nf or rel not in rf:
            print(f"  {label}/{rel}: only in {'reference' if rel in rf else 'new'}")
            ok = False
            continue
        if _sha(rf[rel]) == _sha(nf[rel]):
            print(f"  {label}/{rel}: same")
            continue
        if rel.endswith(".json"):
            keys = _json_diff(json.loads(rf[rel].read_text()), json.loads(nf[rel].read_text()))
            real = [k for k in keys if not _is_wall_clock(k)]
            if not real:
                print(f"  {label}/{rel}: same but wall-clock fields ({', '.join(keys)})")
                continue
            print(f"  {label}/{rel}: DIFFERS in {', '.join(real)}")
        else:
            print(f"  {label}/{rel}: DIFFERS")
        ok = False
    return ok


def cmd_compare(args) -> bool:
    ok = True
    for stage_dir in sorted((args.ref / args.scene).iterdir()):
        if not (stage_dir / "last.json").is_file():
            continue
        stage = stage_dir.name
        if not (args.new / args.scene / stage / "last.json").is_file():
            print(f"{stage}: not in {args.new}")
            ok = False
            continue
        ok &= compare_folders(_last(args.ref, args.scene, stage), _last(args.new, args.scene, stage), stage)
    return ok


def cmd_replay(args) -> bool:
    import torch

    from drops_core.pipeline.config import load_pipeline
    from drops_core.pipeline.context import StageContext
    from drops_core.pipeline.runner import _torch_state_for_stage
    from drops_core.scene import load_scene

    ref_art = _last(args.ref, args.scene, args.stage)
    manifest = json.loads((ref_art / "manifest.json").read_text())
    torch.set_num_threads(int(manifest["env"].get("threads", torch.get_num_threads())))
    spec = load_pipeline(profile=manifest.get("profile", "cpu")).stages[args.stage]
    # the reference artifact's own inputs (its manifest names their keys), not whatever ran last upstream
    inputs = {d: args.ref / args.scene / d / manifest["inputs"][d] for d in spec.needs}
    scene = load_scene(args.scene_path or REPO / "scenes" / args.scene)
    module = importlib.import_module(spec.module)
    with tempfile.TemporaryDirectory(prefix=f"replay-{args.stage}-") as tmp:
        out, outputs_dir, scratch = (Path(tmp) / n for n in ("out", "outputs", "scratch"))
        for d in (out, outputs_dir, scratch):
            d.mkdir()
        ctx = StageContext(
            stage=args.stage,
            scene=scene,
            params=spec.params,
            config=spec.typed_params(),
            out=out,
            outputs_dir=outputs_dir,
            device="cpu",
            inputs=inputs,
            profile=manifest.get("profile", "cpu"),
            scratch=scratch,
            show_progress=False,
        )
        with _torch_state_for_stage(deterministic=True):
            module.run(ctx)
        return compare_folders(ref_art, out, args.stage)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("ref", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--scene", default="demo")
    r = sub.add_parser("replay")
    r.add_argument("ref", type=Path)
    r.add_argument("--scene", default="demo")
    r.add_argument("--scene-path", type=Path, default=None)
    r.add_argument("--stage", required=True)
    args = ap.parse_args(argv)
    ok = cmd_compare(args) if args.cmd == "compare" else cmd_replay(args)
    print("identical" if ok else "DIFFERENT")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
