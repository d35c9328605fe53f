"""Remission, range and points-per-ring distributions of the two real scans in
../shared/data/real/ against synthetic scans, as one picture; and remission scaled per scan
to a median of 0.25, as bundles with `remission_reference = 0.25` feed it to the network
(here the median of the scan's points; the projector takes it over the image's pixels).

    python3 export/results/real-scans/compare.py OUT.png SYNTH_ROOT [OLD_SYNTH_ROOT]

SYNTH_ROOT (and OLD_SYNTH_ROOT) are datasets `lidarseg-export synth` wrote; their sequence 08
is read, every 50th frame. The KITTI scan is the front camera's crop (azimuth within +-40
degrees), so the synthetic scans are cropped alike. Needs numpy and matplotlib.
"""

import glob
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

REAL = "../shared/data/real"
HDL64_UP, HDL64_DOWN, HDL64_BEAMS = 3.0, -25.0, 64


def kitti_scan(path):
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def front_crop(points):
    azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    keep = np.abs(azimuth) < 40.0
    return points[keep]


def rings(points):
    """Ring per point from its elevation, as the range image's rows are."""
    xy = np.hypot(points[:, 0], points[:, 1])
    pitch = np.degrees(np.arctan2(points[:, 2], xy))
    row = np.floor((HDL64_UP - pitch) / (HDL64_UP - HDL64_DOWN) * HDL64_BEAMS)
    return np.clip(row, 0, HDL64_BEAMS - 1).astype(int)


def synthetic(root):
    files = sorted(glob.glob(f"{root}/sequences/08/velodyne/*.bin"))[::50]
    return [front_crop(kitti_scan(f)) for f in files]


def summary(name, scans):
    rem = np.concatenate([s[:, 3] for s in scans])
    rng = np.concatenate([np.linalg.norm(s[:, :3], axis=1) for s in scans])
    q = np.percentile(rem, [5, 25, 50, 75, 95])
    print(
        f"{name}: {len(scans)} scans, {len(rem) // len(scans)} points/scan; remission "
        f"p5/25/50/75/95 {np.round(q, 3).tolist()}, share < 0.01: {np.mean(rem < 0.01):.3f}; "
        f"range median {np.median(rng):.1f} m"
    )
    return rem, rng


REFERENCE = 0.25


def scaled(rem):
    """Remission scaled so that its median is REFERENCE (runtime::projection::remission)."""
    return rem * REFERENCE / max(float(np.median(np.clip(rem, 0.0, 1.0))), 0.02)


def main():
    out, roots = sys.argv[1], sys.argv[2:]
    kitti = front_crop(kitti_scan(f"{REAL}/kitti-object-000008.bin"))
    nus = np.fromfile(f"{REAL}/nuscenes-lidar-top.pcd.bin", dtype=np.float32).reshape(-1, 5)
    sets = [("real KITTI HDL-64E (front crop)", [kitti])]
    names = ["synthetic, this generator", "synthetic, previous generator"]
    for name, root in zip(names, roots):
        sets.append((name, synthetic(root)))
    fig, axes = plt.subplots(1, 5, figsize=(25, 4.2))
    for name, scans in sets:
        rem, rng = summary(name, scans)
        axes[0].hist(rem, bins=50, range=(0, 1), density=True, histtype="step", label=name)
        rem_s = np.concatenate([scaled(s[:, 3]) for s in scans])
        q = np.round(np.percentile(rem_s, [5, 25, 50, 75, 95]), 3).tolist()
        print(f"  scaled to a median of {REFERENCE}: p5/25/50/75/95 {q}")
        axes[4].hist(rem_s, bins=50, range=(0, 1), density=True, histtype="step", label=name)
        axes[1].hist(rng, bins=60, range=(0, 80), density=True, histtype="step", label=name)
        per_ring = np.mean([np.bincount(rings(s), minlength=HDL64_BEAMS) for s in scans], axis=0)
        axes[2].plot(per_ring, label=name)
    rem_n = nus[:, 3] / 255.0
    print(
        f"real nuScenes HDL-32E: {len(nus)} points; intensity/255 p5/50/95 "
        f"{np.round(np.percentile(rem_n, [5, 50, 95]), 3).tolist()}"
    )
    nus_s = scaled(rem_n)
    print(
        f"  scaled to a median of {REFERENCE}: p5/25/50/75/95 "
        f"{np.round(np.percentile(nus_s, [5, 25, 50, 75, 95]), 3).tolist()}"
    )
    axes[4].hist(
        nus_s, bins=50, range=(0, 1), density=True, histtype="step", label="real nuScenes HDL-32E"
    )
    axes[3].bar(np.arange(32), np.bincount(nus[:, 4].astype(int), minlength=32))
    axes[0].set_title("remission (KITTI scale)")
    axes[1].set_title("range, m")
    axes[2].set_title("points per ring (HDL-64E rows), per scan")
    axes[3].set_title("real nuScenes HDL-32E: points per ring")
    axes[4].set_title(f"remission scaled per scan to a median of {REFERENCE}")
    axes[0].legend(fontsize=8)
    axes[4].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main()
