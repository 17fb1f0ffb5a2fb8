"""Core benchmarks: detection, binary and multi-label repair, memory, first-call latency.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench_core.py``). Prints a Markdown table
of medians with the target of each line and, in the same run, the ratio against a vectorized
numpy reference (detection) and the pure-Python reference of ``tests/reference.py`` (repair, on
a crop). Copy the output into docs/benchmarks.md with the date and the machine.
"""

import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "tests"))

import wellcomposed as wc  # noqa: E402
from wellcomposed import data  # noqa: E402


def median_time(func, repeat=7):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        func()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def interleaved_times(mask, repeat, methods=("paper", "greedy", "minimal")):
    """Median seconds of ``wc.repair(mask, seed=1, method=m)`` per method, the methods taking
    turns so that load from other jobs hits every method alike."""
    times = {m: [] for m in methods}
    for _ in range(repeat):
        for method in methods:
            t0 = time.perf_counter()
            wc.repair(mask, seed=1, method=method)
            times[method].append(time.perf_counter() - t0)
    return {m: float(np.median(v)) for m, v in times.items()}


def numpy_count_critical(mask):
    """Vectorized numpy reference of Definitions 4.2/4.3 (padded: outside is background)."""
    m = np.pad(mask != 0, ((0, 1), (0, 1), (0, 1))).astype(np.int8)
    c1 = 0
    for axis in range(3):
        a, b = [ax for ax in range(3) if ax != axis]

        def sl(da, db, m=m, a=a, b=b):
            idx = [slice(None)] * 3
            idx[a] = slice(da, m.shape[a] - 1 + da)
            idx[b] = slice(db, m.shape[b] - 1 + db)
            return m[tuple(idx)]

        p00, p01, p10, p11 = sl(0, 0), sl(0, 1), sl(1, 0), sl(1, 1)
        c1 += int(np.count_nonzero((p00 == p11) & (p01 == p10) & (p00 != p01)))
    corners = [m[a:m.shape[0] - 1 + a, b:m.shape[1] - 1 + b, c:m.shape[2] - 1 + c]
               for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    total = sum(x.astype(np.int8) for x in corners)
    c2 = 0
    for t in range(4):  # corner t and its opposite 7 - t
        u, v = corners[t], corners[7 - t]
        pair_in = (u == 1) & (v == 1) & (total == 2)
        pair_out = (u == 0) & (v == 0) & (total == 6)
        c2 += int(np.count_nonzero(pair_in | pair_out))
    return c1, c2


MEMORY_SCRIPT = r"""
import json, sys, numpy as np, wellcomposed as wc
from wellcomposed import data

def rss(field):
    for line in open('/proc/self/status'):
        if line.startswith(field):
            return int(line.split()[1]) * 1024
kind = sys.argv[1]
labels = data.load_tissue()
vol = (labels == 2).astype(np.uint8) if kind == 'binary' else labels
wc.repair(np.eye(2, dtype=vol.dtype), seed=0); wc.repair_labels(np.eye(2, dtype=vol.dtype), seed=0)
del labels
import tracemalloc
open('/proc/self/clear_refs', 'w').write('5')  # reset the peak RSS
base = rss('VmRSS:')
tracemalloc.start()
result = wc.repair(vol, seed=0) if kind == 'binary' else wc.repair_labels(vol, seed=0)
traced = tracemalloc.get_traced_memory()[1]
peak = rss('VmHWM:')
output = result.image.nbytes + result.changed.nbytes
print(json.dumps({'extra_bytes': peak - base, 'traced': traced, 'output': output,
                  'voxels': vol.size}))
"""

FIRST_CALL_SCRIPT = r"""
import time
t = time.perf_counter()
import numpy as np, wellcomposed as wc
m = np.random.default_rng(0).random((20, 20, 20)) < 0.3
wc.count_critical(m); wc.repair(m, seed=0); wc.repair_labels(m.astype(np.uint8) * 3, seed=0)
print(time.perf_counter() - t)
"""


def in_subprocess(script, *args):
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                         check=True)
    return out.stdout.strip().splitlines()[-1]


def main():
    rows = []

    def row(what, value, target, ok, note=""):
        rows.append((what, value, target, "yes" if ok else "**no**", note))

    labels = data.load_tissue()
    # warm up every kernel specialization used below
    wc.count_critical(np.eye(3, dtype=np.uint8))
    wc.repair(np.eye(3, dtype=bool), seed=0)
    wc.repair_labels(np.eye(3, dtype=np.uint8), seed=0)

    # --- detection ----------------------------------------------------------------------------
    n = 256
    z, y, x = np.ogrid[:n, :n, :n]
    rng = np.random.default_rng(0)
    tiled = np.zeros((n, n, n), np.uint8)
    tiled[:197, :233, :189] = labels == 2  # real grey-matter mask in a 256^3 volume
    t_fast = median_time(lambda: wc.count_critical(tiled))
    t_np = median_time(lambda: numpy_count_critical(tiled), repeat=3)
    assert tuple(wc.count_critical(tiled)) == numpy_count_critical(tiled)
    gvox = tiled.size / t_fast / 1e9
    row("detection, 256³ uint8 (real GM mask)", f"{gvox:.2f} Gvox/s ({t_fast * 1e3:.1f} ms)",
        "≥ 1 Gvox/s", gvox >= 1, f"numpy reference {t_np * 1e3:.0f} ms: ×{t_np / t_fast:.0f}")
    empty = np.zeros((n, n, n), np.uint8)
    t_empty = median_time(lambda: wc.count_critical(empty))
    row("scan of an empty 256³ volume", f"{t_empty * 1e3:.1f} ms", "ITK: 3.7 s", True,
        f"×{3.7 / t_empty:.0f} faster than ITK")
    noisy = (rng.random((n, n, n)) < 0.5).astype(np.uint8)
    t_noisy = median_time(lambda: wc.count_critical(noisy))
    row("detection, 256³ uniform noise p=0.5", f"{noisy.size / t_noisy / 1e9:.2f} Gvox/s", "—",
        True)
    t_lab = median_time(lambda: wc.count_critical_labels(labels))
    row("count_critical_labels, tissue (4 labels, 8.7 Mvox)", f"{t_lab * 1e3:.1f} ms", "—", True)

    # --- binary repair -------------------------------------------------------------------------
    for name, value in (("CSF", 1), ("GM", 2), ("WM", 3)):
        mask = labels == value
        t = median_time(lambda: wc.repair(mask, seed=1))
        res = wc.repair(mask, seed=1)
        found = res.stats.found
        row(f"binary repair, tissue {name} mask ({mask.size / 1e6:.1f} Mvox, {found} configs)",
            f"{t * 1e3:.1f} ms", "≤ 55 ms", t <= 0.055,
            f"{res.stats.changed} voxels changed; ITK: 1.6 s")

    # --- methods beyond the paper (issue 6 targets), same masks, same run --------------------
    for name, value in (("CSF", 1), ("GM", 2), ("WM", 3)):
        mask = labels == value
        paper_changed = np.mean([wc.repair(mask, seed=s).stats.changed for s in range(5)])
        times = interleaved_times(mask, 7)
        t_paper = times["paper"]
        for method, target in (("greedy", 0.93), ("minimal", 0.80)):
            changed = np.mean([wc.repair(mask, seed=s, method=method).stats.changed
                               for s in range(5)])
            t = times[method]
            ratio, slow = changed / paper_changed, t / t_paper
            row(f'"{method}" vs "paper", {name} mask: voxels changed', f"×{ratio:.3f}",
                f"≤ ×{target}", ratio <= target,
                f"{changed:.0f} vs {paper_changed:.0f} (mean of 5 seeds)")
            row(f'"{method}" vs "paper", {name} mask: time', f"×{slow:.2f}", "≤ ×3", slow <= 3,
                f"{t * 1e3:.0f} ms vs {t_paper * 1e3:.0f} ms")

    # --- the same on a noisy G3 image (results.md), where the descent does most of the work ----
    noisy = data.add_noise_g3(labels == 3, 0.4, seed=0)
    times = interleaved_times(noisy, 3)
    t_paper = times["paper"]
    found = wc.count_critical(noisy).total
    for method in ("greedy", "minimal"):
        slow = times[method] / t_paper
        row(f'"{method}" vs "paper", WM + G3 noise σ=0.4 ({found} configs): time',
            f"×{slow:.2f}", "≤ ×3", slow <= 3,
            f"{times[method]:.2f} s vs {t_paper:.2f} s (median of 3, interleaved)")

    # --- multi-label repair ---------------------------------------------------------------------
    t = median_time(lambda: wc.repair_labels(labels, seed=1))
    res = wc.repair_labels(labels, seed=1)
    row("4-label repair, tissue (order 1,2,3,0)", f"{t * 1e3:.1f} ms", "≤ 160 ms", t <= 0.160,
        f"{res.stats.changed} voxels changed; ITK: 3.3 s")

    # --- against the pure-Python reference on a crop ---------------------------------------------
    try:
        import reference

        crop = labels[80:104, 100:124, 80:104] == 1
        t_ref = median_time(lambda: reference.ref_repair(crop, 1), repeat=1)
        t_fast = median_time(lambda: wc.repair(crop, seed=1))
        same = np.array_equal(reference.ref_repair(crop, 1), wc.repair(crop, seed=1).image)
        row("binary repair vs pure-Python reference, 24³ CSF crop",
            f"×{t_ref / t_fast:.0f} faster", "identical output", same,
            f"{t_fast * 1e3:.2f} ms vs {t_ref * 1e3:.0f} ms")
    except ImportError:
        pass

    # --- memory and first call in fresh processes ----------------------------------------------
    for kind, target in (("binary", 2.0), ("labels", 6.0)):
        runs = [json.loads(in_subprocess(MEMORY_SCRIPT, kind)) for _ in range(3)]
        n = runs[0]["voxels"]
        rss = float(np.median([r["extra_bytes"] for r in runs])) / n
        traced = float(np.median([r["traced"] for r in runs])) / n
        output = runs[0]["output"] / n
        working = max(rss, traced) - output
        what = "binary (uint8 GM mask)" if kind == "binary" else "4-label (uint8 tissue)"
        row(f"peak extra memory, {what}", f"{working:.2f} B/voxel working + {output:.0f} "
            f"result", f"≤ {target:g} B/voxel", working <= target and rss <= target + output,
            f"peak RSS increase {rss:.2f}, numpy peak {traced:.2f} B/voxel, both including "
            f"the result (image + changed mask, {output:.0f} B/voxel); median of 3 processes")
    in_subprocess(FIRST_CALL_SCRIPT)  # make sure the cache is warm
    first = float(np.median([float(in_subprocess(FIRST_CALL_SCRIPT)) for _ in range(3)]))
    row("new process: import + first count/repair/repair_labels", f"{first:.2f} s", "≤ 1 s",
        first <= 1.0, "numba cache warm")

    import numba

    print(f"# wellcomposed {wc.__version__} core benchmarks")
    print(f"{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
          f"numba {numba.__version__}; single thread; medians\n")
    print("| what | measured | target | met | notes |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
