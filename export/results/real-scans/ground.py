"""How the two real scans' ground lies to their sensor, against the simulator's, and what two
bundles call the real scans' points, as one picture.

    python3 export/results/real-scans/ground.py OUT.png SYNTH_ROOT NAME_A PRED_A NAME_B PRED_B

SYNTH_ROOT is a dataset `lidarseg-export synth` wrote (its sequence 08, every 100th frame).
PRED_A and PRED_B are roots of `lidarseg-export predict` output on the imported real scans, each
holding `kitti/` and `nuscenes/` (`kitti/sequences/00/predictions/000000.label`). The road
ahead of the sensor (4-20 m ahead, within 2 m of the sensor's line, lower than 1.3 m below
it) gets a least-squares plane (points more than twice the residual's deviation from it
dropped, five rounds): its pitch, roll and height. Needs numpy and matplotlib.
"""

import glob
import sys
import tomllib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

REAL = "../shared/data/real"
CLASSES = "configs/semantic-kitti.toml"


def points(path, floats):
    return np.fromfile(path, dtype=np.float32).reshape(-1, floats)[:, :3].astype(np.float64)


def road_plane(xyz, ahead=(4.0, 20.0), half_width=2.0):
    """Pitch and roll (degrees) and height (m) of the road ahead of the sensor."""
    m = (
        (xyz[:, 0] > ahead[0])
        & (xyz[:, 0] < ahead[1])
        & (np.abs(xyz[:, 1]) < half_width)
        & (xyz[:, 2] < -1.3)
    )
    p = xyz[m]
    if len(p) < 50:
        return None
    for _ in range(5):
        a = np.c_[p[:, 0], p[:, 1], np.ones(len(p))]
        (sx, sy, z0), *_ = np.linalg.lstsq(a, p[:, 2], rcond=None)
        res = p[:, 2] - a @ np.array([sx, sy, z0])
        p = p[np.abs(res) < max(0.03, 2.0 * res.std())]
    return np.degrees(np.arctan(sx)), np.degrees(np.arctan(sy)), z0, len(p)


def colours():
    with open(CLASSES, "rb") as f:
        classes = tomllib.load(f)
    lut = np.zeros((1 << 16, 3))
    for train, raw in zip(classes["train"], classes["raw_of_train"]):
        b, g, r = train["colour_bgr"]
        lut[raw] = (r / 255.0, g / 255.0, b / 255.0)
    names = {raw: t["name"] for t, raw in zip(classes["train"], classes["raw_of_train"])}
    return lut, names


def shares(labels, names):
    ids, counts = np.unique(labels, return_counts=True)
    order = np.argsort(-counts)
    return ", ".join(
        f"{names.get(int(ids[i]), ids[i])} {100.0 * counts[i] / len(labels):.1f}%" for i in order[:7]
    )


def main():
    out, synth_root = sys.argv[1], sys.argv[2]
    runs = list(zip(sys.argv[3::2], sys.argv[4::2]))
    scans = {
        "kitti": points(f"{REAL}/kitti-object-000008.bin", 4),
        "nuscenes": points(f"{REAL}/nuscenes-lidar-top.pcd.bin", 5),
    }
    print("| scan | pitch | roll | tilt | road height | points |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, xyz in scans.items():
        for ahead, where in [((4.0, 20.0), "ahead"), ((-20.0, -4.0), "behind")]:
            plane = road_plane(xyz, ahead)
            if plane is None:
                continue
            pitch, roll, z0, n = plane
            print(
                f"| real {name}, 4-20 m {where} | {pitch:.2f} | {roll:.2f} | "
                f"{np.hypot(pitch, roll):.2f} | {z0:.3f} | {n} |"
            )
    tilts = []
    for f in sorted(glob.glob(f"{synth_root}/sequences/08/velodyne/*.bin"))[::50]:
        plane = road_plane(points(f, 4))
        if plane is not None:
            tilts.append((np.hypot(plane[0], plane[1]), plane[2]))
    t = np.array(tilts)
    print(
        f"| synthetic, {len(t)} scans, 4-20 m ahead: median (largest) | | | "
        f"{np.median(t[:, 0]):.2f} ({t[:, 0].max():.2f}) | {np.median(t[:, 1]):.3f} | |"
    )
    lut, names = colours()
    fig, axes = plt.subplots(2, 1 + len(runs), figsize=(6 * (1 + len(runs)), 11))
    for row, (name, xyz) in enumerate(scans.items()):
        side = axes[row, 0]
        m = (xyz[:, 0] > 4) & (xyz[:, 0] < 20) & (np.abs(xyz[:, 1]) < 10) & (xyz[:, 2] < -1.0)
        side.scatter(xyz[m, 1], xyz[m, 2], s=0.5, c="k")
        pitch, roll, z0, _ = road_plane(xyz)
        y = np.linspace(-10, 10, 2)
        at_12m = z0 + np.tan(np.radians(pitch)) * 12.0
        side.plot(
            y,
            at_12m + np.tan(np.radians(roll)) * y,
            "r-",
            label=f"road plane 12 m ahead (pitch {pitch:.1f}, roll {roll:.1f} deg)",
        )
        side.axhline(-1.73, color="b", ls="--", label="the simulator's road (level, 1.73 m below)")
        side.set_title(f"real {name}: road 4-20 m ahead, seen from behind")
        side.set_xlabel("y (left), m")
        side.set_ylabel("z, m")
        side.legend(fontsize=8)
        for col, (run, root) in enumerate(runs, start=1):
            labels = np.fromfile(
                f"{root}/{name}/sequences/00/predictions/000000.label", dtype=np.uint32
            ) & 0xFFFF
            print(f"{run} on real {name}: {shares(labels, names)}")
            ax = axes[row, col]
            near = np.hypot(xyz[:, 0], xyz[:, 1]) < 40
            ax.scatter(xyz[near, 0], xyz[near, 1], s=0.3, c=lut[labels[near]])
            ax.set_aspect("equal")
            ax.set_title(f"{run} on real {name} (bird's-eye, 40 m)")
    fig.tight_layout()
    fig.savefig(out, dpi=70)


if __name__ == "__main__":
    main()
