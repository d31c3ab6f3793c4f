"""ROS messages made from arrays, in a ``rosbags`` typestore (ROS 1 Noetic's or ROS 2's)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

NS = 1_000_000_000


class Messages:
    """Builders of the messages this package writes, for one typestore."""

    def __init__(self, typestore, ros1: bool) -> None:
        self.store = typestore
        self.ros1 = ros1
        self.t = typestore.types

    def time(self, ns: int):
        return self.t["builtin_interfaces/msg/Time"](sec=int(ns // NS), nanosec=int(ns % NS))

    def header(self, ns: int, frame_id: str):
        kind = self.t["std_msgs/msg/Header"]
        if self.ros1:
            return kind(seq=0, stamp=self.time(ns), frame_id=frame_id)
        return kind(stamp=self.time(ns), frame_id=frame_id)

    def image(self, ns: int, frame_id: str, pixels: np.ndarray, encoding: str | None = None):
        """A raw ``sensor_msgs/Image``: grey as mono8 (mono16 for uint16), three channels as bgr8."""
        pixels = np.ascontiguousarray(pixels)
        channels = 1 if pixels.ndim == 2 else pixels.shape[2]
        if encoding is None:
            encoding = {1: "mono16" if pixels.dtype == np.uint16 else "mono8", 3: "bgr8", 4: "bgra8"}[channels]
        h, w = pixels.shape[:2]
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(ns, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=w * channels * pixels.dtype.itemsize, data=pixels.view(np.uint8).ravel())

    def compressed_image(self, ns: int, frame_id: str, pixels: np.ndarray, fmt: str = "png"):
        """A ``sensor_msgs/CompressedImage`` (``fmt``: png or jpeg)."""
        import cv2

        ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", pixels)
        if not ok:
            raise ValueError(f"cannot encode a {pixels.shape} image as {fmt}")
        return self.t["sensor_msgs/msg/CompressedImage"](header=self.header(ns, frame_id), format=fmt,
                                                         data=buf.ravel())

    def camera_info(self, ns: int, frame_id: str, K: np.ndarray, width: int, height: int):
        K = np.asarray(K, dtype=np.float64)
        P = np.hstack([K, np.zeros((3, 1))])
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        matrices = dict(d=np.zeros(5), k=K.ravel(), r=np.eye(3).ravel(), p=P.ravel())
        if self.ros1:  # ROS 1 spells them D, K, R, P
            matrices = {key.upper(): value for key, value in matrices.items()}
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, frame_id), height=height, width=width, distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **matrices)

    def point_cloud(self, ns: int, frame_id: str, points: np.ndarray, dtype=np.float32):
        """An unorganised ``sensor_msgs/PointCloud2`` with x, y, z and, for N x 4 points, intensity
        (N x 5: and ``time``, seconds since the scan's first point, as the Velodyne driver writes)."""
        points = np.asarray(points)
        names = ["x", "y", "z", "intensity", "time"][: points.shape[1]]
        size = np.dtype(dtype).itemsize
        datatype = 7 if size == 4 else 8
        field = self.t["sensor_msgs/msg/PointField"]
        fields = [field(name=n, offset=k * size, datatype=datatype, count=1) for k, n in enumerate(names)]
        data = np.ascontiguousarray(points, dtype=np.dtype(dtype).newbyteorder("<"))
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(ns, frame_id), height=1, width=len(points), fields=fields, is_bigendian=False,
            point_step=size * len(names), row_step=size * len(names) * len(points), data=data.view(np.uint8).ravel(),
            is_dense=True)

    def pose(self, T: np.ndarray):
        T = np.asarray(T, dtype=np.float64)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))

    def transform(self, ns: int, parent: str, child: str, T: np.ndarray):
        T = np.asarray(T, dtype=np.float64)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self.t["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                rotation=self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))

    def tf(self, transforms: list):
        return self.t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def odometry(self, ns: int, frame_id: str, child: str, T: np.ndarray, covariance: np.ndarray | None = None):
        cov = np.zeros(36) if covariance is None else np.asarray(covariance, dtype=np.float64).ravel()
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(ns, frame_id), child_frame_id=child,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(T), covariance=cov),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=self.t["geometry_msgs/msg/Twist"](linear=self._vector(), angular=self._vector()),
                covariance=np.zeros(36)))

    def _vector(self):
        return self.t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)

    def path(self, ns: int, frame_id: str, stamps_ns: list[int], poses: np.ndarray):
        stamped = self.t["geometry_msgs/msg/PoseStamped"]
        return self.t["nav_msgs/msg/Path"](header=self.header(ns, frame_id), poses=[
            stamped(header=self.header(t, frame_id), pose=self.pose(T)) for t, T in zip(stamps_ns, poses)])

    def line_markers(self, ns: int, frame_id: str, namespace: str, segments: list[tuple[np.ndarray, np.ndarray]],
                     rgba=(0.1, 0.8, 0.2, 1.0), width: float = 0.3):
        """A ``visualization_msgs/MarkerArray`` of one LINE_LIST marker, a segment per pair of points."""
        t = self.t
        point = t["geometry_msgs/msg/Point"]
        identity = self.pose(np.eye(4))
        marker = t["visualization_msgs/msg/Marker"]
        fields = dict(
            header=self.header(ns, frame_id), ns=namespace, id=0, type=5, action=0, pose=identity,
            scale=t["geometry_msgs/msg/Vector3"](x=width, y=0.0, z=0.0),
            color=t["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
            lifetime=self._duration(0), frame_locked=False,
            points=[point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for pair in segments for p in pair],
            colors=[], text="", mesh_resource="", mesh_use_embedded_materials=False)
        wanted = marker.__dataclass_fields__
        if "texture_resource" in wanted:  # ROS 2 Iron and later
            fields.update(texture_resource="", texture=t["sensor_msgs/msg/CompressedImage"](
                header=self.header(ns, frame_id), format="", data=np.zeros(0, np.uint8)),
                uv_coordinates=[], mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)))
        return t["visualization_msgs/msg/MarkerArray"](markers=[marker(**{k: v for k, v in fields.items() if k in wanted})])

    def _duration(self, ns: int):
        kind = self.t["builtin_interfaces/msg/Duration"]
        return kind(sec=int(ns // NS), nanosec=int(ns % NS))
