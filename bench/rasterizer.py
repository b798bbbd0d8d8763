"""Benchmark drops_core.render.rasterize: median forward / forward+backward time and peak memory.

    python bench/rasterizer.py                     # cpp backend + dense reference where it fits
    python bench/rasterizer.py --backends cpp,torch --sizes 5000:128,20000:128 --reps 5

Scenes: N Gaussians uniform over the image, on-screen std-dev 1-3 px, opacity 0.1-0.9,
D=3, float32 (testing.bench_scene).  Each (N, size, backend) runs in a fresh subprocess;
peak memory = peak RSS minus the RSS after building the scene (CPU) or
torch.cuda.max_memory_allocated (gsplat).  The dense reference (float64, every Gaussian x
every pixel) runs forward-only when N*H*W <= --ref-limit, forward+backward when
N*H*W <= --ref-bwd-limit.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

DEFAULT_SIZES = "5000:128,5000:256,20000:128,20000:256,100000:128,100000:256"


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field):
                return int(line.split()[1])
    return 0


def _one(n: int, size: int, backend: str, reps: int, do_bwd: bool) -> dict:
    import torch

    from drops_core.render import rasterize
    from drops_core.render.reference import rasterize_reference
    from drops_core.render.testing import bench_scene

    dev = "cuda" if backend == "gsplat" else "cpu"
    s = bench_scene(n, size, size)
    if backend == "reference":
        s = {k: (v.double() if torch.is_tensor(v) else v) for k, v in s.items()}
    s = {k: (v.to(dev) if torch.is_tensor(v) else v) for k, v in s.items()}
    keys = ("means", "quats", "scales", "opacities", "features")

    def call(inp):
        if backend == "reference":
            f, d, a = rasterize_reference(**inp, K=s["K"], w2c=s["w2c"], width=size, height=size)
        else:
            out = rasterize(**inp, K=s["K"], w2c=s["w2c"], width=size, height=size, backend=backend)
            f, d, a = out.features, out.depth, out.alpha
        return f.sum() + d.sum() + a.sum()

    def sync():
        if dev == "cuda":
            torch.cuda.synchronize()

    base = _rss_kib("VmRSS")
    if dev == "cuda":
        torch.cuda.reset_peak_memory_stats()
    res = {"n": n, "size": size, "backend": backend}
    for mode in ["fwd", "fwdbwd"] if do_bwd else ["fwd"]:
        times = []
        for it in range(reps + 1):
            inp = {k: s[k].clone().requires_grad_(mode == "fwdbwd") for k in keys}
            sync()
            t0 = time.perf_counter()
            if mode == "fwd":
                with torch.no_grad():
                    call(inp)
            else:
                call(inp).backward()
            sync()
            if it > 0 or reps == 1:  # first run is warm-up (kernel build, allocator)
                times.append(time.perf_counter() - t0)
        res[mode] = statistics.median(times)
        res[mode + "_best"] = min(times)
    if dev == "cuda":
        res["peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
    else:
        res["peak_mib"] = max(0, _rss_kib("VmHWM") - base) / 1024
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backends", default="cpp", help="comma list of cpp,torch,gsplat")
    ap.add_argument("--sizes", default=DEFAULT_SIZES, help="comma list of N:size")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--ref-limit", type=float, default=1.0e8, help="max N*H*W for the reference forward")
    ap.add_argument("--ref-bwd-limit", type=float, default=2.0e7, help="max N*H*W for reference fwd+bwd")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    ap.add_argument("--one", nargs=4, metavar=("N", "SIZE", "BACKEND", "BWD"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        import torch

        if a.threads:
            torch.set_num_threads(a.threads)
        n, size, backend, bwd = int(a.one[0]), int(a.one[1]), a.one[2], a.one[3] == "1"
        reps = 1 if backend == "reference" else a.reps
        print(json.dumps(_one(n, size, backend, reps, bwd)))
        return

    import torch

    sizes = [tuple(int(x) for x in item.split(":")) for item in a.sizes.split(",")]
    backends = [b for b in a.backends.split(",") if b]
    print(
        f"# rasterizer bench: torch {torch.__version__}, threads {a.threads or torch.get_num_threads()}, "
        f"cpus {os.cpu_count()}, reps {a.reps} (median; best in brackets)"
    )
    hdr = f"{'N':>7} {'HxW':>8} {'backend':>9} {'fwd s':>16} {'fwd+bwd s':>16} {'peak MiB':>9}"
    print(hdr)
    print("-" * len(hdr))
    for n, size in sizes:
        runs = list(backends)
        if n * size * size <= a.ref_limit:
            runs.append("reference")
        for backend in runs:
            bwd = backend != "reference" or n * size * size <= a.ref_bwd_limit
            cmd = [
                sys.executable,
                __file__,
                "--one",
                str(n),
                str(size),
                backend,
                "1" if bwd else "0",
                "--reps",
                str(a.reps),
                "--threads",
                str(a.threads),
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                msg = (proc.stderr.strip().splitlines() or ["failed"])[-1]
                print(f"{n:>7} {size:>4}x{size:<3} {backend:>9}  error: {msg}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            fb = f"{r['fwdbwd']:.4f} [{r['fwdbwd_best']:.4f}]" if "fwdbwd" in r else "-"
            print(
                f"{n:>7} {size:>4}x{size:<3} {backend:>9} {r['fwd']:.4f} [{r['fwd_best']:.4f}] "
                f"{fb:>16} {r['peak_mib']:>9.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
