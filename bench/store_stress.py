"""Two processes committing one stage of one artifact store at once; prints failures, leaked temp folders and
whether refs.json kept both profiles. Run it against any checkout to compare stores:

    PYTHONPATH=<checkout> python bench/store_stress.py --commits 400 [--same-key]

(the committer is the one tests/test_store_concurrency.py runs; both processes start their first commit together).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_store_concurrency import COMMITTER  # noqa: E402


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
