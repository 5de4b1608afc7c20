"""Times OpenCV StereoBM on a pair and prints the ratio to our medians (JSON lines given)."""
import json
import statistics
import sys
import time

import cv2
import numpy as np


def bm_median_ms(left, right, disparities, runs):
    cv2.setNumThreads(1)  # the same as ours: one thread
    bm = cv2.StereoBM_create(numDisparities=disparities, blockSize=7)
    for _ in range(10):
        bm.compute(left, right)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        bm.compute(left, right)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main():
    lp, rp, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
    ours = {16: json.loads(sys.argv[4]), 20: json.loads(sys.argv[5]), 32: json.loads(sys.argv[6])}
    left = cv2.imread(lp, cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(rp, cv2.IMREAD_GRAYSCALE)
    assert left is not None and right is not None, "cannot read the pair"
    h, w = left.shape
    print(f"pair {w}x{h}, 7x7, one thread each; OpenCV {cv2.__version__}, numpy {np.__version__}")
    print("ours: C4 ZNCC + left-right validation + sub-pixel; StereoBM: SAD with its defaults (prefilter, speckle off)")
    print("paper (1992): 48 s on a SPARC, 6 s on four DSPs (256x256)")
    bm = {d: bm_median_ms(left, right, d, runs) for d in (16, 32)}
    rows = []
    for d_ours, d_bm in ((16, 16), (32, 32), (20, 32), (20, 16)):
        o = ours[d_ours]["median_ms"]
        ratio = bm[d_bm] / o
        rows.append({"ours_disparities": d_ours, "ours_median_ms": round(o, 4),
                     "stereobm_disparities": d_bm, "stereobm_median_ms": round(bm[d_bm], 4),
                     "stereobm_over_ours": round(ratio, 2), "target": 10.0, "met": ratio >= 10.0})
        print(f"  ours {d_ours:>2} disparities {o:8.3f} ms   StereoBM {d_bm:>2} disparities {bm[d_bm]:8.3f} ms"
              f"   ratio {ratio:6.2f}x {'(>= 10x target met)' if ratio >= 10 else '(below the 10x target)'}")
    print(json.dumps({"comparison": rows}))


if __name__ == "__main__":
    main()
