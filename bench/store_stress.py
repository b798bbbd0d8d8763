"""Two processes committing one stage of one artifact store at once; prints failures, leaked temp folders and
whether refs.json kept both profiles. Run it against any checkout to compare stores:

    PYTHONPATH=<checkout> python bench/store_stress.py --commits 400 [--same-key]

(the committer below is the loop tests/pipeline/test_store_concurrency.py runs; both processes start their first commit
together).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

# One committing process: argv = store, who, commits, same|diff, barrier folder; prints "FAILURES n".
COMMITTER = textwrap.dedent("""
    import sys, time, traceback
    from pathlib import Path
    from drops_core.pipeline import ArtifactStore
    store, who, n, same = ArtifactStore(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4] == "same"
    barrier = Path(sys.argv[5])
    (barrier / who).touch()  # start together: both processes are imported and ready before the first commit
    while len(list(barrier.iterdir())) < 2:
        time.sleep(0.001)
    failures = 0
    for i in range(n):
        key = "k" if same else f"{who}-{i % 7}"
        try:
            tmp = store.begin("sc", "st", key)
            (tmp / "out.txt").write_text(f"{who} {i}")
            store.commit(tmp, "sc", "st", key, {"profile": who, "i": i})
        except Exception:
            failures += 1
            traceback.print_exc()
    print("FAILURES", failures)
""")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commits", type=int, default=400)
    ap.add_argument("--same-key", action="store_true", help="both processes commit the same key")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        store, barrier = Path(d) / "store", Path(d) / "barrier"
        barrier.mkdir()
        mode = "same" if a.same_key else "diff"
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", COMMITTER, str(store), who, str(a.commits), mode, str(barrier)],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
                cwd=d,
            )
            for who in ("p1", "p2")
        ]
        failures = [int(p.communicate()[0].split()[-1]) for p in procs]
        sd = store / "sc" / "st"
        leaked = [p for p in sd.iterdir() if p.name.startswith((".tmp-", ".old-")) or ".part" in p.name]
        refs = json.loads((sd / "refs.json").read_text()) if (sd / "refs.json").is_file() else {}
        print(
            json.dumps(
                {
                    "store": os.environ.get("PYTHONPATH", "(installed)"),
                    "commits_per_process": a.commits,
                    "same_key": a.same_key,
                    "failures": failures,
                    "leaked_temp": len(leaked),
                    "refs_profiles": sorted(refs),
                }
            )
        )


if __name__ == "__main__":
    main()
