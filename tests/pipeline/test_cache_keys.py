"""Cache keys cover what changes a stage's result, and nothing else: the runner, the scene format, the native kernel
and every imported drops_core file (named relative to the package root, also with a pipeline file outside the repo),
the thread count; not docstrings or comments. Scene files are re-hashed when their stamps cannot be trusted."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from drops_core.pipeline import ArtifactStore, Runner, hashing, load_pipeline
from drops_core.pipeline.hashing import code_digest, source_digest

ROOT = Path(__file__).resolve().parents[2]

# Runs in a subprocess whose drops_core is a copy: computes the keys, applies each edit to the copy, recomputes.
DRIVER = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    from drops_core.pipeline import ArtifactStore, Runner, load_pipeline
    pipe, scene, store, copy = (Path(a) for a in sys.argv[1:5])
    edits = json.loads(sys.argv[5])

    import drops_core
    assert Path(drops_core.__file__).is_relative_to(copy), drops_core.__file__

    def keys():
        r = Runner(load_pipeline(pipe), scene, store=ArtifactStore(store), show_progress=False)
        return {n: r.key(n) for n in r.config.stages}, sorted(r._ingredients["plain"]["code"])

    out = {"base": keys()}
    for name, (rel, old, new) in edits.items():
        f = copy / rel
        src = f.read_text()
        assert old in src, (rel, old)
        f.write_text(src.replace(old, new, 1))
        out[name] = keys()
        f.write_text(src)
    print(json.dumps(out))
""")

EDITS = {
    "runner": [
        "drops_core/pipeline/runner.py",
        'log = logging.getLogger("drops")',
        'log = logging.getLogger("drops")\n_EDITED = 1',
    ],
    "format": ["drops_core/scene/spec.py", "FORMAT_VERSION = 1", "FORMAT_VERSION = 1\n_EDITED = 1"],  # via format.py
    "cameras": [
        "drops_core/cameras.py",
        "from __future__ import annotations",
        "from __future__ import annotations\n_EDITED = 1",
    ],
    "kernel": ["drops_core/render/_cpu_kernel.cpp", "#include", "// edited\n#include"],
    "docstring": ["drops_core/pipeline/runner.py", "The DAG runner:", "The DAG runner (a doc edit):"],
    "comment": ["drops_core/scene/spec.py", "FORMAT_VERSION = 1", "# a comment\nFORMAT_VERSION = 1  # and another"],
}


@pytest.fixture(scope="module")
def keys_after_edits(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keys")
    copy = tmp / "copy"
    shutil.copytree(ROOT / "drops_core", copy / "drops_core", ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    elsewhere = tmp / "elsewhere"  # a pipeline file and stage package outside the repo, as bench/batch use them
    (elsewhere / "keystages").mkdir(parents=True)
    (elsewhere / "keystages" / "__init__.py").write_text("")
    (elsewhere / "keystages" / "plain.py").write_text(
        "from drops_core.cameras import look_at\n\ndef run(ctx):\n    pass\n"
    )
    (elsewhere / "keystages" / "renders.py").write_text(
        "from drops_core.render import rasterize\n\ndef run(ctx):\n    pass\n"
    )
    (elsewhere / "pipeline.yaml").write_text(
        textwrap.dedent("""
        profiles: {cpu: {device: cpu}}
        stages:
          plain: {module: keystages.plain, needs: [], params: {}, outs: []}
          renders: {module: keystages.renders, needs: [], params: {}, outs: []}
    """)
    )
    from tests.conftest import make_tiny_scene

    scene = make_tiny_scene(tmp / "scene")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(copy), str(elsewhere)]))
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            DRIVER,
            str(elsewhere / "pipeline.yaml"),
            str(scene),
            str(tmp / "store"),
            str(copy),
            json.dumps(EDITS),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        cwd=tmp,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_runner_scene_format_and_imported_files_are_in_every_key(keys_after_edits):
    base, names = keys_after_edits["base"]
    assert {
        "drops_core/pipeline/runner.py",
        "drops_core/scene/format.py",
        "drops_core/cameras.py",
        "keystages/plain.py",
    } <= set(names)
    assert all("/" in n for n in names)  # package-relative, never a bare basename that could collide
    for edit in ("runner", "format"):
        keys = keys_after_edits[edit][0]
        assert keys["plain"] != base["plain"] and keys["renders"] != base["renders"], edit


def test_an_imported_drops_core_file_changes_the_key_with_a_pipeline_outside_the_repo(keys_after_edits):
    base = keys_after_edits["base"][0]
    assert keys_after_edits["cameras"][0]["plain"] != base["plain"]


def test_the_native_kernel_source_is_in_the_key_of_stages_that_render(keys_after_edits):
    base = keys_after_edits["base"][0]
    keys = keys_after_edits["kernel"][0]
    assert keys["renders"] != base["renders"]
    assert keys["plain"] == base["plain"]  # a stage that does not render is not invalidated


def test_docstring_and_comment_edits_keep_every_key(keys_after_edits):
    assert keys_after_edits["docstring"][0] == keys_after_edits["base"][0]
    assert keys_after_edits["comment"][0] == keys_after_edits["base"][0]


def test_source_digest_ignores_docstrings_and_comments_but_not_code(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('"""Doc."""\nimport os\n\n\ndef g(x):\n    """Doc."""\n    return x + 1\n')
    d0 = source_digest(f)
    f.write_text('"""Another doc."""\nimport os  # why\n\ndef g(x):\n    """Changed."""\n\n    return x + 1\n')
    assert source_digest(f) == d0
    f.write_text('"""Doc."""\nimport os\n\n\ndef g(x):\n    return x + 2\n')
    assert source_digest(f) != d0


def test_stage_code_names_are_package_relative():
    names = code_digest("stages.dmp_fit", [], ROOT)
    assert "drops_core/render/_cpu_kernel.cpp" in names and "drops_core/pipeline/runner.py" in names
    assert len({Path(n).name for n in names}) < len(names)  # basenames repeat (__init__.py): paths keep them apart


# -- environment and scene files (in-process) -------------------------------------------------------------------
@pytest.fixture
def plain(tmp_path, monkeypatch, tiny_scene):
    proj = tmp_path / "proj"
    (proj / "envstages").mkdir(parents=True)
    (proj / "envstages" / "__init__.py").write_text("")
    (proj / "envstages" / "s.py").write_text("def run(ctx):\n    (ctx.out / 'o.txt').write_text('x')\n")
    (proj / "pipeline.yaml").write_text(
        "profiles: {cpu: {device: cpu}}\nstages:\n  s: {module: envstages.s, needs: [], params: {}, outs: [o.txt]}\n"
    )
    monkeypatch.syspath_prepend(str(proj))
    monkeypatch.setenv("DROPS_OUTPUTS", str(tmp_path / "outputs"))
    store = ArtifactStore(tmp_path / "store")

    def make(**kw):
        return Runner(load_pipeline(proj / "pipeline.yaml"), tiny_scene, store=store, show_progress=False, **kw)

    make.scene = tiny_scene
    return make


def test_thread_count_is_in_cpu_keys_and_status_says_so(plain):
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        plain().run()
        k1 = plain().key("s")
        torch.set_num_threads(2)
        r = plain()
        assert r.key("s") != k1
        st = r.status()[0]
        assert st.state == "stale" and "environment threads: 1 -> 2" in st.reasons
    finally:
        torch.set_num_threads(n)


def test_scene_file_edited_in_place_with_same_size_and_mtime_is_seen(plain, monkeypatch):
    monkeypatch.setattr(hashing, "RACY_WINDOW_NS", -(10**18))  # trust every recorded stamp (no racy re-hash)
    plain().run()
    img = plain.scene / "video" / "0000_00.png"
    st = img.stat()
    data = bytearray(img.read_bytes())
    data[-20] ^= 0xFF  # inside the IEND-adjacent CRC/IDAT bytes: same size
    img.write_bytes(bytes(data))
    os.utime(img, ns=(st.st_atime_ns, st.st_mtime_ns))  # size and mtime as before; ctime moved on
    s = plain().status()[0]
    assert s.state == "stale" and "scene files changed" in s.reasons


def test_status_verify_rehashes_scene_files_whose_stamps_lie(plain, monkeypatch):
    monkeypatch.setattr(hashing, "RACY_WINDOW_NS", -(10**18))
    plain().run()
    cache = plain().store.root / "tiny" / ".filehash.json"  # one per scene
    data = json.loads(cache.read_text())
    img = str((plain.scene / "video" / "0000_00.png").resolve())
    data[img][-1] = "0" * 64  # a stale digest under stamps that still match (e.g. a file system that keeps them)
    cache.write_text(json.dumps(data))
    assert plain().status()[0].state == "stale"  # the trusted, wrong digest gives another key
    st = plain(rehash_scene=True).status(verify=True)[0]
    assert st.state == "cached", st.reasons  # re-hashed: the artifact is the scene's


def test_status_names_the_old_key_scheme_once(plain):
    plain().run()
    r = plain()
    last_file = r.store.stage_dir("tiny", "s") / "last.json"
    last = json.loads(last_file.read_text())
    del last["env"]  # as last.json files written before this key scheme
    last["code"] = {k: "0" * 64 for k in last["code"]}
    last_file.write_text(json.dumps(last))
    shutil.rmtree(r.artifact("s"))
    reasons = plain().status()[0].reasons
    assert len(reasons) == 1 and "previous cache-key scheme" in reasons[0], reasons
