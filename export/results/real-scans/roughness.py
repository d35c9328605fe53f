"""How rough the ground near the sensor is: the two real scans against synthetic sequences.

    python3 export/results/real-scans/roughness.py [SYNTH_ROOT ...]

Near-ground points are those 4-20 m from the sensor (horizontally) and 1.3-2.3 m below it.
They are binned into 0.5 m x 0.5 m cells; a cell of at least 4 points gets the standard
deviation of its heights. Printed: the cells' 50th, 75th and 90th percentile and the share of
cells over 2 cm, for each real scan and for every 100th scan of each SYNTH_ROOT's sequence 08,
there also per class (the class most of a cell's points carry). Standard library only.
"""

import array
import glob
import math
import sys
import tomllib
from collections import Counter, defaultdict

REAL = "../shared/data/real"
CLASSES = "configs/semantic-kitti.toml"
CELL_M = 0.5
NEAR_M, FAR_M = 4.0, 20.0
LOW_Z, HIGH_Z = -2.3, -1.3


def points(path, floats):
    values = array.array("f")
    with open(path, "rb") as f:
        values.frombytes(f.read())
    return [tuple(values[i * floats : i * floats + 3]) for i in range(len(values) // floats)]


def labels(path):
    values = array.array("I")
    with open(path, "rb") as f:
        values.frombytes(f.read())
    return [v & 0xFFFF for v in values]


def cells(xyz, raw=None):
    """(standard deviation in cm, majority raw label or None) of every cell."""
    binned = defaultdict(list)
    for i, (x, y, z) in enumerate(xyz):
        if NEAR_M <= math.hypot(x, y) <= FAR_M and LOW_Z <= z <= HIGH_Z:
            key = (math.floor(x / CELL_M), math.floor(y / CELL_M))
            binned[key].append((z, raw[i] if raw else None))
    out = []
    for members in binned.values():
        if len(members) < 4:
            continue
        heights = [z for z, _ in members]
        mean = sum(heights) / len(heights)
        spread = math.sqrt(sum((z - mean) ** 2 for z in heights) / len(heights))
        label = Counter(l for _, l in members).most_common(1)[0][0]
        out.append((100.0 * spread, label))
    return out


def quantile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def row(name, found):
    spreads = [s for s, _ in found]
    over = sum(s > 2.0 for s in spreads) / len(spreads)
    p = " / ".join(f"{quantile(spreads, q):.2f}" for q in (0.5, 0.75, 0.9))
    print(f"| {name} | {len(spreads)} | {p} | {over:.3f} |")


def main():
    with open(CLASSES, "rb") as f:
        names = {r["id"]: r["name"] for r in tomllib.load(f)["raw"]}
    print("| points | cells | spread p50 / p75 / p90, cm | share over 2 cm |")
    print("|---|---:|---|---:|")
    row("real KITTI HDL-64E", cells(points(f"{REAL}/kitti-object-000008.bin", 4)))
    row("real nuScenes HDL-32E", cells(points(f"{REAL}/nuscenes-lidar-top.pcd.bin", 5)))
    for root in sys.argv[1:]:
        found = []
        for scan in sorted(glob.glob(f"{root}/sequences/08/velodyne/*.bin"))[::100]:
            label = scan.replace("/velodyne/", "/labels/").replace(".bin", ".label")
            found += cells(points(scan, 4), labels(label))
        row(f"{root}, sequence 08", found)
        by_class = defaultdict(list)
        for spread, label in found:
            by_class[label].append((spread, label))
        for label in sorted(by_class, key=lambda l: -len(by_class[l]))[:5]:
            row(f"{root}: {names.get(label, label)}", by_class[label])


if __name__ == "__main__":
    main()
