"""Core benchmarks: detection, binary and multi-label repair, memory, first-call latency.

Run: ``make bench`` (or ``.venv/bin/python benchmarks/bench_core.py``). Prints a Markdown table
of medians with the target of each line and, in the same run, the ratio against a vectorized
numpy reference (detection) and the pure-Python reference of ``tests/reference.py`` (repair, on
a crop); then the speed sections of issue 16: every call as a multiple of ``vol.copy()`` of the
same volume (interleaved, median of per-round ratios), 1 vs 2 threads, density of
configurations, time per voxel against size. ``--speed [table threads density scaling]`` runs
only those. Copy the output into docs/benchmarks.md with the date and the machine.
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


# --- issue 16: every call as a multiple of a copy of the same volume ----------------------------


def copy_ratios(calls, volume_of, rounds):
    """Median over ``rounds`` of (call time / time of ``volume_of[name].copy()`` in the same
    round), the calls and their copies interleaved so that load from other jobs hits them alike.
    Returns {name: (ratio, median seconds, median copy seconds)}."""
    ratios = {k: [] for k in calls}
    secs = {k: [] for k in calls}
    copies = {k: [] for k in calls}
    for _ in range(rounds):
        for name, func in calls.items():
            vol = volume_of[name]
            t0 = time.perf_counter()
            vol.copy()
            t1 = time.perf_counter()
            func()
            t2 = time.perf_counter()
            ratios[name].append((t2 - t1) / (t1 - t0))
            secs[name].append(t2 - t1)
            copies[name].append(t1 - t0)
    return {k: (float(np.median(ratios[k])), float(np.median(secs[k])),
                float(np.median(copies[k]))) for k in calls}


def padded(labels, n=256):
    out = np.zeros((n, n, n), labels.dtype)
    out[tuple(slice(0, s) for s in labels.shape)] = labels
    return out


def resampled(labels, n):
    """The tissue labels resampled (nearest neighbour) to an n^3 volume."""
    idx = [np.minimum((np.arange(n) * s) // n, s - 1) for s in labels.shape]
    return labels[np.ix_(*idx)]


def speed_section(rounds=15):
    labels = data.load_tissue()
    vol = padded(labels)
    csf = (vol == 1).astype(np.uint8)
    clean = wc.repair_labels(vol, seed=1).image
    for f in (lambda: wc.count_critical(csf), lambda: wc.find_critical(csf),
              lambda: wc.repair(csf, seed=1), lambda: wc.count_critical_labels(vol),
              lambda: wc.find_critical_labels(vol), lambda: wc.repair_labels(vol, seed=1),
              lambda: wc.is_well_composed(vol), lambda: wc.is_well_composed(clean)):
        f()  # compile / load every specialization first
    sites = wc.find_critical(csf)
    n_sites = len(sites.c1) + len(sites.c2)
    found = wc.repair(csf, seed=1).stats.found
    lab_found = wc.count_critical_labels(vol).total
    assert not wc.is_well_composed(vol) and wc.is_well_composed(clean)
    rows = [
        ("count_critical (binary)", lambda: wc.count_critical(csf), csf, "13×", 4),
        (f"find_critical (binary, {n_sites} sites)", lambda: wc.find_critical(csf), csf,
         "33×", 6),
        (f'repair, method "paper" (binary, {found} configurations)',
         lambda: wc.repair(csf, seed=1), csf, "38×", 10),
        (f"count_critical_labels, 4 labels ({lab_found} distinct)",
         lambda: wc.count_critical_labels(vol), vol, "42×", 8),
        ("find_critical_labels, 4 labels", lambda: wc.find_critical_labels(vol), vol, "—", None),
        ('repair_labels, 4 labels, "paper"', lambda: wc.repair_labels(vol, seed=1), vol, "95×",
         20),
        ("is_well_composed, 4 labels, defective", lambda: wc.is_well_composed(vol), vol, "56×", 2),
        ("is_well_composed, 4 labels, clean (repaired)", lambda: wc.is_well_composed(clean),
         clean, "56×", 8),
    ]
    calls = {r[0]: r[1] for r in rows}
    res = copy_ratios(calls, {r[0]: r[2] for r in rows}, rounds)
    out = ["| call | issue 16 before | now | target | met | ms (copy ms) |", "|---|---|---|---|---|---|"]
    for name, _, _, before, target in rows:
        ratio, sec, copy = res[name]
        met = "—" if target is None else ("yes" if ratio <= target else "**no**")
        tgt = "—" if target is None else f"≤ {target}×"
        out.append(f"| `{name}` | {before} | {ratio:.1f}× | {tgt} | {met} | "
                   f"{sec * 1e3:.1f} ({copy * 1e3:.2f}) |")
    return out


def scaling_section(sizes=(64, 128, 256, 384, 512), rounds=5):
    labels = data.load_tissue()
    out = ["| size | voxels | copy ns/vox | count_critical | find_critical | repair | "
           "count_critical_labels | repair_labels |", "|---|---|---|---|---|---|---|---|"]
    for n in sizes:
        lab = resampled(labels, n)
        csf = (lab == 1).astype(np.uint8)
        calls = {"cc": lambda: wc.count_critical(csf), "fc": lambda: wc.find_critical(csf),
                 "rep": lambda: wc.repair(csf, seed=1),
                 "ccl": lambda: wc.count_critical_labels(lab),
                 "repl": lambda: wc.repair_labels(lab, seed=1)}
        for f in calls.values():
            f()
        res = copy_ratios(calls, {"cc": csf, "fc": csf, "rep": csf, "ccl": lab, "repl": lab},
                          rounds if n < 512 else 3)
        copy_ns = np.median([res[k][2] for k in res]) / lab.size * 1e9
        cells = [f"{res[k][1] / lab.size * 1e9:.2f} ns ({res[k][0]:.1f}×)"
                 for k in ("cc", "fc", "rep", "ccl", "repl")]
        out.append(f"| {n}³ | {lab.size / 1e6:.1f} M | {copy_ns:.2f} | " + " | ".join(cells) + " |")
        del lab, csf
    return out


def density_section(rounds=5):
    labels = data.load_tissue()
    csf = padded((labels == 1).astype(np.uint8))
    wm = padded((labels == 3).astype(np.uint8))
    rng = np.random.default_rng(0)
    images = [
        ("empty", np.zeros_like(csf)),
        ("CSF mask, repaired (clean)", wc.repair(csf, seed=1).image),
        ("CSF mask", csf),
        ("WM + G3 noise σ=0.2", data.add_noise_g3(wm, 0.2, seed=0).astype(np.uint8)),
        ("WM + G3 noise σ=0.4", data.add_noise_g3(wm, 0.4, seed=0).astype(np.uint8)),
        ("uniform noise p=0.5", (rng.random(csf.shape) < 0.5).astype(np.uint8)),
    ]
    out = ["| image (256³ uint8) | configurations | count_critical | find_critical | "
           "repair \"paper\" |", "|---|---|---|---|---|"]
    for name, img in images:
        calls = {"cc": lambda: wc.count_critical(img), "fc": lambda: wc.find_critical(img),
                 "rep": lambda: wc.repair(img, seed=1)}
        for f in calls.values():
            f()
        res = copy_ratios(calls, {k: img for k in calls}, rounds)
        total = wc.count_critical(img).total
        cells = [f"{res[k][1] * 1e3:.1f} ms ({res[k][0]:.1f}×)" for k in ("cc", "fc", "rep")]
        out.append(f"| {name} | {total} ({total / img.size * 1e3:.2f}‰) | " + " | ".join(cells)
                   + " |")
    return out


def threads_section(rounds=9):
    labels = data.load_tissue()
    vol = padded(labels)
    csf = (vol == 1).astype(np.uint8)
    clean = wc.repair_labels(vol, seed=1).image
    calls = {
        "count_critical (binary)": lambda t: wc.count_critical(csf, threads=t),
        "find_critical (binary)": lambda t: wc.find_critical(csf, threads=t),
        "count_critical_labels": lambda t: wc.count_critical_labels(vol, threads=t),
        "find_critical_labels": lambda t: wc.find_critical_labels(vol, threads=t),
        "is_well_composed, clean": lambda t: wc.is_well_composed(clean, threads=t),
    }
    out = ["| call (256³) | 1 thread | 2 threads | speed-up | same result |", "|---|---|---|---|---|"]
    for name, f in calls.items():
        same = repr(f(1)) == repr(f(2))
        times = {1: [], 2: []}
        for _ in range(rounds):
            for t in (1, 2):
                t0 = time.perf_counter()
                f(t)
                times[t].append(time.perf_counter() - t0)
        a, b = (float(np.median(times[t])) for t in (1, 2))
        out.append(f"| `{name}` | {a * 1e3:.1f} ms | {b * 1e3:.1f} ms | ×{a / b:.2f} | "
                   f"{'yes' if same else '**no**'} |")
    return out


def header(extra=""):
    import numba

    return (f"{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
            f"numba {numba.__version__}; medians{extra}")


def speed_main(sections):
    print(f"# wellcomposed {wc.__version__} core speed (issue 16)")
    print(header(f"; threads: {detection_threads()} unless stated") + "\n")
    if "table" in sections:
        print("## Calls as multiples of a copy of the same volume (256³ uint8)\n")
        print("\n".join(speed_section()) + "\n")
    if "threads" in sections:
        print("## 1 vs 2 threads\n")
        print("\n".join(threads_section()) + "\n")
    if "density" in sections:
        print("## Density of configurations\n")
        print("\n".join(density_section()) + "\n")
    if "scaling" in sections:
        print("## Time per voxel against size (tissue resampled to n³)\n")
        print("\n".join(scaling_section()) + "\n")


def detection_threads():
    from wellcomposed.detection import _n_threads

    return _n_threads(None)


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
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed", nargs="*", metavar="SECTION",
                        choices=["table", "threads", "density", "scaling"],
                        help="only the issue-16 speed sections (default: all four)")
    args = parser.parse_args()
    if args.speed is not None:
        speed_main(args.speed or ["table", "threads", "density", "scaling"])
    else:
        main()
        print()
        speed_main(["table", "threads", "density", "scaling"])
