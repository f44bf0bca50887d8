"""A camera sequence in the layout of ``shared/sequences``: ``images/``, ``timestamps.txt``,
``groundtruth_tum.txt`` and ``calib.yaml``; its frames undistorted with OpenCV, and the
ORB-SLAM3 settings file for the undistorted camera.

Undistorted here rather than by ORB-SLAM3: its own undistortion of the KITTI frames lost track
in a trial, and every condition of the benchmark then gets the same undistortion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from sky_filter_ros.filter import elevation


@dataclass
class Sequence:
    """The frames (paths, seconds from the first), ground truth (t, xyz, quaternion xyzw) and
    calibration of one sequence folder."""

    folder: Path
    images: list[Path]
    stamps: np.ndarray
    groundtruth: np.ndarray | None  # (M, 8): t x y z qx qy qz qw
    width: int
    height: int
    fps: float
    camera_matrix: np.ndarray
    distortion: np.ndarray
    model: str = "pinhole"  # or "equidistant" (OpenCV's fisheye model)
    _maps: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    _new_k: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def open(cls, folder: str | Path, first: int = 0, count: int = 0) -> Sequence:
        """The sequence in ``folder``; ``first`` and ``count`` (0: all) select its frames."""
        folder = Path(folder)
        calib = yaml.safe_load((folder / "calib.yaml").read_text())
        by_stem = {p.stem: p for p in sorted((folder / "images").iterdir())
                   if p.suffix.lower() in (".png", ".jpg", ".jpeg")}
        rows = []
        for line in (folder / "timestamps.txt").read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0] in by_stem:
                rows.append((by_stem[parts[0]], float(parts[1])))
        if not rows:
            raise ValueError(f"{folder}: no frame of timestamps.txt is in images/")
        rows = rows[first:first + count if count else None]
        gt_file = folder / "groundtruth_tum.txt"
        gt = None
        if gt_file.is_file():
            gt = np.loadtxt(gt_file, comments="#", ndmin=2)
        return cls(folder, [r[0] for r in rows], np.array([r[1] for r in rows]), gt,
                   int(calib["width"]), int(calib["height"]), float(calib.get("fps", 10)),
                   np.array(calib["camera_matrix"], float).reshape(3, 3),
                   np.array(calib.get("distortion", [0, 0, 0, 0]), float),
                   str(calib.get("distortion_model", "pinhole")))

    def new_camera_matrix(self) -> np.ndarray:
        """The intrinsics of the undistorted frames (no black border: alpha 0)."""
        if self._new_k is None:
            size = (self.width, self.height)
            if self.model == "equidistant":
                self._new_k = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
                    self.camera_matrix, self.distortion[:4], size, np.eye(3), balance=0.0)
            else:
                self._new_k, _ = cv2.getOptimalNewCameraMatrix(
                    self.camera_matrix, self.distortion, size, 0.0, size)
        return self._new_k

    def undistort(self, image: np.ndarray) -> np.ndarray:
        if self._maps is None:
            size, new_k = (self.width, self.height), self.new_camera_matrix()
            if self.model == "equidistant":
                self._maps = cv2.fisheye.initUndistortRectifyMap(
                    self.camera_matrix, self.distortion[:4], np.eye(3), new_k, size, cv2.CV_16SC2)
            else:
                self._maps = cv2.initUndistortRectifyMap(
                    self.camera_matrix, self.distortion, None, new_k, size, cv2.CV_16SC2)
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)

    def gravity_from_oxts(self) -> list[elevation.Gravity]:
        """Each frame's lens and up in cam0's optical frame, as the node has them from an IMU
        and camera_info (``camera.orientation: gravity``): the OXTS roll and pitch nearest in
        time (``oxts/``: file j is the sample j/100 s after the first image) turned by
        calib.yaml's cam0 <- IMU rotation (R_cam0_velo R_velo_imu)."""
        calib = yaml.safe_load((self.folder / "calib.yaml").read_text())
        r_cam_imu = (np.array(calib["R_cam0_velo"]).reshape(3, 3)
                     @ np.array(calib["R_velo_imu"]).reshape(3, 3))
        samples = {int(p.stem): p for p in (self.folder / "oxts").glob("*.txt")}
        indices = np.array(sorted(samples))
        k = self.camera_matrix
        lens = elevation.Lens(self.width, self.height, float(k[0, 0]), float(k[1, 1]),
                              float(k[0, 2]), float(k[1, 2]), "plumb_bob",
                              tuple(float(v) for v in self.distortion))
        out = []
        for t in self.stamps:
            j = int(indices[np.abs(indices - t * 100).argmin()])
            roll, pitch = (float(v) for v in samples[j].read_text().split()[3:5])
            cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
            # R = Rz(yaw) Ry(pitch) Rx(roll); up in the IMU frame is R^T z, free of yaw
            up = r_cam_imu @ np.array([-sp, sr * cp, cr * cp])
            up /= np.linalg.norm(up)
            out.append(elevation.Gravity(lens, (float(up[0]), float(up[1]), float(up[2]))))
        return out

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` as recorded (greyscale or BGR)."""
        image = cv2.imread(str(self.images[index]), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"{self.images[index]}: unreadable image")
        return image

    def orb_slam3_settings(self, path: Path, n_features: int = 2000) -> Path:
        """An ORB-SLAM3 monocular settings file for the undistorted frames."""
        k = self.new_camera_matrix()
        text = f"""%YAML:1.0
Camera.type: "PinHole"
Camera.fx: {k[0, 0]:.6f}
Camera.fy: {k[1, 1]:.6f}
Camera.cx: {k[0, 2]:.6f}
Camera.cy: {k[1, 2]:.6f}
Camera.k1: 0.0
Camera.k2: 0.0
Camera.p1: 0.0
Camera.p2: 0.0
Camera.width: {self.width}
Camera.height: {self.height}
Camera.fps: {self.fps:g}
Camera.RGB: 1
ORBextractor.nFeatures: {n_features}
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.1
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 1.0
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.15
Viewer.CameraLineWidth: 2.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -10.0
Viewer.ViewpointZ: -0.1
Viewer.ViewpointF: 2000.0
"""
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        return path
