"""Small fake benchmark datasets in the exact published layouts, with known ground truth.

Every writer builds its clouds from one set of world points, so that a pair's source moved by
its ground truth lands exactly on its target (same points, same order).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from gcnet import io


def rigid(rng, angle_deg: float | None = None, translation: float = 1.0) -> np.ndarray:
    """A random (4, 4) rigid transform (uniform rotation, or one of ``angle_deg`` about a random axis)."""
    T = np.eye(4)
    if angle_deg is None:
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    else:
        axis = rng.normal(size=3)
        T[:3, :3] = Rotation.from_rotvec(np.radians(angle_deg) * axis / np.linalg.norm(axis)).as_matrix()
    T[:3, 3] = rng.uniform(-translation, translation, 3)
    return T


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


# ----------------------------------------------------------------------------------- 3DMatch


def write_fragments(folder: Path, poses: list[np.ndarray], world: np.ndarray) -> None:
    """cloud_bin_<k>.pth: the world points in fragment k's frame (pose k = T_world_frag_k),
    pickled float64 arrays as in the published data."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, pose in enumerate(poses):
        with open(folder / f"cloud_bin_{k}.pth", "wb") as f:
            pickle.dump(apply(np.linalg.inv(pose), world), f, protocol=2)


def write_pair_list(path: Path, entries, prefix: str = "") -> None:
    """A KPConv-style pair list from (scene, src k, tgt k, T_tgt_src, overlap) entries."""
    info = {"src": [], "tgt": [], "rot": [], "trans": [], "overlap": []}
    for scene, ks, kt, T, overlap in entries:
        info["src"].append(f"{prefix}{scene}/cloud_bin_{ks}.pth")
        info["tgt"].append(f"{prefix}{scene}/cloud_bin_{kt}.pth")
        info["rot"].append(T[:3, :3].copy())
        info["trans"].append(T[:3, 3:4].copy())
        info["overlap"].append(np.float64(overlap))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(info, f, protocol=4)


def spd(rng) -> np.ndarray:
    a = rng.normal(size=(6, 6))
    return a @ a.T + 6 * np.eye(6)


def write_threedmatch(root: Path, rng, scenes=("scene-a", "scene-b"), fragments: int = 4,
                      benchmark: str = "3DMatch", reversed_pairs=((2, 3),)):
    """A test split: fragments, ``<benchmark>.pkl`` and gt.log/gt.info per scene.

    gt.log holds every pair (i, j), i < j; the pair list holds each as src = j, tgt = i, except
    ``reversed_pairs`` (listed as src = i, tgt = j). Returns {scene: (poses, {(i, j): info})}.
    """
    truth, entries = {}, []
    for scene in scenes:
        world = rng.uniform(-2, 2, (60, 3))
        poses = [rigid(rng) for _ in range(fragments)]
        write_fragments(root / "test" / scene, poses, world)
        log, infos = [], {}
        for i in range(fragments):
            for j in range(i + 1, fragments):
                T_i_j = np.linalg.inv(poses[i]) @ poses[j]
                infos[(i, j)] = spd(rng)
                log.append((i, j, fragments, T_i_j))
                if (i, j) in reversed_pairs:
                    entries.append((scene, i, j, np.linalg.inv(T_i_j), 0.5))
                else:
                    entries.append((scene, j, i, T_i_j, 0.3 + 0.01 * j))
        gt = root / "benchmarks" / benchmark / scene
        gt.mkdir(parents=True)
        io.write_gt_log(gt / "gt.log", log)
        io.write_gt_info(gt / "gt.info", [(i, j, fragments, infos[(i, j)]) for i, j, _, _ in log])
        truth[scene] = (poses, infos)
    write_pair_list(root / f"{benchmark}.pkl", entries, prefix="test/")
    return truth


# ------------------------------------------------------------------------------------- KITTI


def kitti_calibration() -> np.ndarray:
    """A T_cam_velo like KITTI's: velodyne x forward, z up -> camera z forward, y down."""
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.2, 0.4], degrees=True).as_matrix() @ T[:3, :3]
    T[:3, 3] = [0.004, -0.076, -0.27]
    return T


def write_kitti_sequence(root: Path, sequence: int, positions_z, world: np.ndarray, Tr: np.ndarray, rng) -> np.ndarray:
    """One sequence whose camera drives along its z axis through ``positions_z`` (metres), with
    a slow yaw; scans are the world points in each velodyne frame. Returns the poses (K, 4, 4)."""
    folder = root / "sequences" / f"{sequence:02d}"
    (folder / "velodyne").mkdir(parents=True)
    poses = []
    for k, z in enumerate(positions_z):
        P = np.eye(4)
        P[:3, :3] = Rotation.from_euler("y", 0.5 * k, degrees=True).as_matrix()
        P[:3, 3] = [0.1 * np.sin(k), 0.0, z]
        poses.append(P)
        velo = apply(np.linalg.inv(Tr) @ np.linalg.inv(P), world)
        scan = np.concatenate([velo, rng.random((len(velo), 1))], axis=1).astype("<f4")
        scan.tofile(folder / "velodyne" / f"{k:06d}.bin")
    (root / "poses").mkdir(exist_ok=True)
    np.savetxt(root / "poses" / f"{sequence:02d}.txt", np.array([P[:3].reshape(-1) for P in poses]), fmt="%.12e")
    lines = [f"P{c}: " + " ".join(["7.0e+02"] + ["0.0"] * 11) for c in range(4)]
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in Tr[:3].reshape(-1)))
    (folder / "calib.txt").write_text("\n".join(lines) + "\n")
    return np.array(poses)


# --------------------------------------------------------------------------------------- MVP


def write_mvp(path: Path, rng, split: str, count: int = 3, points: int = 64) -> dict:
    """An MVP-RG file of ``split`` ("train": aligned src/tgt; "test": rotated clouds and transforms)."""
    import h5py

    src = rng.uniform(-0.5, 0.5, (count, points, 3)).astype(np.float32)
    labels = rng.integers(0, 16, count)
    data = {"cat_labels": labels, "match_level": rng.integers(0, 3, count), "rot_level": rng.integers(0, 2, count)}
    if split == "train":
        data.update(src=src, tgt=src[:, ::-1].copy())
    else:
        transforms = np.stack([rigid(rng, translation=0.5) for _ in range(count)]).astype(np.float32)
        tgt = np.stack([apply(T.astype(np.float64), s) for T, s in zip(transforms, src)]).astype(np.float32)
        data.update(rotated_src=src, rotated_tgt=tgt, transforms=transforms)
    with h5py.File(path, "w") as f:
        for key, value in data.items():
            f.create_dataset(key, data=value)
    return data
