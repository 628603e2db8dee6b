"""ROS bags without ROS (``rosbags``, pure Python): a ``sensor_msgs/PointCloud2`` read into the robot's base frame
through the bag's ``tf`` / ``tf_static``, and a plan written as ``trajectory_msgs/JointTrajectory``.

Reading takes ROS 2 bags (a folder with ``metadata.yaml``, SQLite ``.db3`` or ``.mcap`` storage) and ROS 1 ``.bag``
files (``rosbags.highlevel.AnyReader``; the tests write ROS 2 bags, ROS 1 reading is not tested here). A cloud's
x / y / z fields may sit at any offset with any numeric type, in either byte order; organized or not; NaN points (no
return) are dropped. Its ``header.frame_id`` is brought into ``base_frame`` by the chain of transforms the bag holds:
every ``tf_static`` transform, and of ``tf`` the latest at or before the cloud's stamp. A depth image is read raw
(``sensor_msgs/Image``) or as a ``sensor_msgs/CompressedImage`` of ``compressed_depth_image_transport``'s
"compressedDepth" PNG format, what robots usually record (decoded with Pillow; its RVL variant is not read). Writing
makes a ROS 2 bag folder (MCAP storage by default, or SQLite).
"""

from __future__ import annotations

import contextlib
import io
import struct
from collections import deque
from pathlib import Path

import numpy as np

from ..errors import InputError, ProblemError

# sensor_msgs/PointField datatypes -> NumPy
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
TF_TOPICS = ("/tf_static", "/tf")


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@contextlib.contextmanager
def _reader(path: str | Path):
    """The open ``AnyReader`` of the bag at ``path``; a file that is no bag (a header rosbags cannot read, a
    truncated file) is a ``ProblemError`` naming it."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    path = Path(path)
    if not path.exists():
        raise InputError(f"bag not found: {path}")
    try:
        reader = AnyReader([path], default_typestore=_typestore())
        reader.open()
    except AnyReaderError as exc:
        raise ProblemError(f"bag '{path}' cannot be read: {exc}") from exc
    try:
        yield reader
    finally:
        reader.close()


def _points(msg) -> np.ndarray:
    """(N, 3) float64 of a PointCloud2's x, y, z (any offsets and numeric types), NaN points dropped."""
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in "xyz" if name not in fields]
    if missing:
        raise InputError(f"PointCloud2 without field(s) {missing}; it has {sorted(fields)}")
    order = ">" if msg.is_bigendian else "<"
    for name in "xyz":
        if fields[name].datatype not in _FIELD_TYPES:
            raise InputError(f"PointCloud2 field {name} has datatype {fields[name].datatype}; valid: 1-8")
    dtype = np.dtype(
        {
            "names": list("xyz"),
            "formats": [order + _FIELD_TYPES[fields[n].datatype] for n in "xyz"],
            "offsets": [fields[n].offset for n in "xyz"],
            "itemsize": msg.point_step,
        }
    )
    count = msg.width * msg.height
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.row_step)[
        :, : msg.width * msg.point_step
    ]
    structured = np.ascontiguousarray(rows).view(dtype).reshape(count)
    P = np.stack([structured[n].astype(np.float64) for n in "xyz"], axis=1)
    return P[np.all(np.isfinite(P), axis=1)]


def _matrix(transform) -> np.ndarray:
    """(4, 4) of a geometry_msgs/Transform."""
    from scipy.spatial.transform import Rotation

    r, t = transform.rotation, transform.translation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def _chain(edges: dict[tuple[str, str], np.ndarray], base: str, frame: str) -> np.ndarray:
    """T_base_frame through the parent -> child transforms ``edges`` (either direction), or an ``InputError``."""
    if base == frame:
        return np.eye(4)
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), T in edges.items():
        graph.setdefault(parent, []).append((child, T))
        graph.setdefault(child, []).append((parent, np.linalg.inv(T)))
    found, queue = {base: np.eye(4)}, deque([base])
    while queue:
        node = queue.popleft()
        for nxt, T in graph.get(node, ()):
            if nxt not in found:
                found[nxt] = found[node] @ T
                queue.append(nxt)
    if frame not in found:
        known = sorted(graph)
        raise InputError(
            f"no tf chain from '{base}' to '{frame}' in the bag: from '{base}' it reaches {sorted(found)}; "
            f"frames in tf: {known}"
        )
    return found[frame]


def _message(reader, path, topic: str, msgtypes: str | tuple[str, ...], index: int):
    """The ``index``-th message on ``topic`` (of ``msgtypes``: one or a tuple of accepted types), or an ``InputError``
    naming what the bag has."""
    accepted = (msgtypes,) if isinstance(msgtypes, str) else tuple(msgtypes)
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        raise InputError(f"{path}: no topic '{topic}'; its topics: {sorted({c.topic for c in reader.connections})}")
    if conns[0].msgtype not in accepted:
        raise InputError(f"{path}: '{topic}' carries {conns[0].msgtype}, not {' or '.join(accepted)}")
    for k, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
        if k == index:
            return reader.deserialize(raw, conn.msgtype)
    raise InputError(f"{path}: '{topic}' has no message {index}")


def _base_from(reader, base_frame: str, header) -> np.ndarray:
    """T_base_frame of a message's ``header.frame_id`` at its stamp, through the bag's tf_static and tf."""
    stamp = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
    edges: dict[tuple[str, str], np.ndarray] = {}
    tf = [c for c in reader.connections if c.topic in TF_TOPICS]
    for conn, _, raw in reader.messages(connections=tf):
        for ts in reader.deserialize(raw, conn.msgtype).transforms:
            when = ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec
            if conn.topic == "/tf_static" or when <= stamp:  # the latest at or before the message (bag order)
                edges[(ts.header.frame_id, ts.child_frame_id)] = _matrix(ts.transform)
    return _chain(edges, base_frame, header.frame_id)


def read_bag_cloud(path: str | Path, topic: str, *, base_frame: str, index: int = 0) -> np.ndarray:
    """(N, 3) m: the ``index``-th PointCloud2 on ``topic`` of the bag at ``path``, in ``base_frame``."""
    with _reader(path) as reader:
        msg = _message(reader, path, topic, "sensor_msgs/msg/PointCloud2", index)
        T = _base_from(reader, base_frame, msg.header)
    points = _points(msg)
    return points @ T[:3, :3].T + T[:3, 3]


DEPTH_ENCODINGS = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}  # uint16 mm, float32 m (REP 118)
DEPTH_MSGTYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
# compressed_depth_image_transport: "<encoding>; compressedDepth png" (ROS 2) or "<encoding>; compressedDepth" (older)
COMPRESSED_DEPTH_FORMATS = (["compressedDepth", "png"], ["compressedDepth"])
_DEPTH_HEADER = struct.Struct("<iff")  # ConfigHeader {int32 format; float depthQuantA; float depthQuantB;}


def _raw_depth(image) -> np.ndarray:
    """(H, W) uint16 mm or float32 m of a sensor_msgs/Image (REP 118 encodings, either byte order, any step)."""
    if image.encoding not in DEPTH_ENCODINGS:
        raise InputError(f"depth image encoding '{image.encoding}' is not read; valid: {sorted(DEPTH_ENCODINGS)}")
    dtype = np.dtype(DEPTH_ENCODINGS[image.encoding]).newbyteorder(">" if image.is_bigendian else "<")
    rows = np.frombuffer(bytes(image.data), dtype=np.uint8).reshape(image.height, image.step)
    return np.ascontiguousarray(rows[:, : image.width * dtype.itemsize]).view(dtype).astype(dtype.newbyteorder("="))


def _compressed_depth(msg, path, topic: str) -> np.ndarray:
    """(H, W) uint16 mm or float32 m (NaN: no return) of a compressedDepth CompressedImage: a 12-byte header, then a
    16-bit grayscale PNG of the depth in mm (16UC1 / mono16) or, for 32FC1, of the quantized inverse depth v
    (depth = depthQuantA / (v - depthQuantB), v = 0: no return), as compressed_depth_image_transport decodes it."""
    from PIL import Image, UnidentifiedImageError

    encoding, sep, kind = msg.format.partition(";")
    encoding = encoding.strip()
    if not sep or kind.split() not in COMPRESSED_DEPTH_FORMATS:
        raise InputError(
            f"{path}: '{topic}' is a CompressedImage of format '{msg.format}', which is not read; valid: "
            "'<encoding>; compressedDepth png' or '<encoding>; compressedDepth' (compressed_depth_image_transport, "
            "PNG)"
        )
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(
            f"{path}: '{topic}' compressedDepth encoding '{encoding}' is not read; valid: {sorted(DEPTH_ENCODINGS)}"
        )
    data = bytes(msg.data)
    if len(data) <= _DEPTH_HEADER.size:
        raise ProblemError(
            f"bag '{path}': '{topic}' compressedDepth message of {len(data)} bytes: no room for its "
            f"{_DEPTH_HEADER.size}-byte header and a PNG"
        )
    _, quant_a, quant_b = _DEPTH_HEADER.unpack_from(data)
    try:  # a corrupt PNG may fail in Pillow in many ways (OSError, SyntaxError, ValueError, zlib.error...)
        with Image.open(io.BytesIO(data[_DEPTH_HEADER.size :]), formats=["PNG"]) as img:
            img.load()
            mode, values = img.mode, np.asarray(img)
    except UnidentifiedImageError as exc:
        raise ProblemError(f"bag '{path}': '{topic}' compressedDepth PNG cannot be decoded: it is no PNG") from exc
    except Exception as exc:
        raise ProblemError(f"bag '{path}': '{topic}' compressedDepth PNG cannot be decoded: {exc}") from exc
    # 16-bit grayscale: mode 'I;16' (recent Pillow, uint16) or 'I' (older Pillow, int32 holding 0..65535)
    sixteen = mode in ("I;16", "I;16B") or (
        mode == "I" and values.min(initial=0) >= 0 and values.max(initial=0) < 65536
    )
    if not sixteen or values.ndim != 2:
        raise ProblemError(
            f"bag '{path}': '{topic}' compressedDepth PNG is mode '{mode}', not 16-bit grayscale ('I;16' or 'I')"
        )
    values = values.astype(np.uint16)
    if DEPTH_ENCODINGS[encoding] == "u2":
        return values
    if not (np.isfinite(quant_a) and np.isfinite(quant_b)):
        raise ProblemError(f"bag '{path}': '{topic}' compressedDepth header: depthQuantA/B {quant_a}, {quant_b}")
    with np.errstate(divide="ignore", invalid="ignore"):  # in float32, as the ROS decoder
        depth = np.float32(quant_a) / (values.astype(np.float32) - np.float32(quant_b))
    depth[values == 0] = np.nan
    return depth


def read_bag_depth(
    path: str | Path, depth_topic: str, info_topic: str, *, base_frame: str, index: int = 0
) -> np.ndarray:
    """The organized cloud (H, W, 3) m in ``base_frame`` (NaN: no return) of the ``index``-th depth image on
    ``depth_topic`` with the intrinsics of the first ``CameraInfo`` on ``info_topic``, its optical frame brought to the
    base by the bag's tf (``cloud_from_depth``). The image is a raw ``Image`` (16UC1 / mono16 millimetres or 32FC1
    metres, REP 118) or, as robots usually record it, a ``CompressedImage`` in compressed_depth_image_transport's
    "compressedDepth" PNG format (16UC1 mm, or 32FC1 as quantized inverse depth)."""
    return _bag_depth(path, depth_topic, info_topic, base_frame, index)[0]


def read_bag_view(path: str | Path, depth_topic: str, info_topic: str, *, base_frame: str, index: int = 0):
    """``read_bag_depth``'s organized cloud as a ``DepthView``, its origin the camera centre (the translation of the
    optical frame's pose in ``base_frame``): what ``solve`` takes to certify against the image's pixel grid."""
    from .surface import DepthView

    organized, T = _bag_depth(path, depth_topic, info_topic, base_frame, index)
    return DepthView(organized, T[:3, 3])


def _bag_depth(path, depth_topic: str, info_topic: str, base_frame: str, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(the organized cloud, the camera's (4, 4) pose in the base frame) of ``read_bag_depth``."""
    from .depth import cloud_from_depth

    with _reader(path) as reader:
        image = _message(reader, path, depth_topic, DEPTH_MSGTYPES, index)
        info = _message(reader, path, info_topic, "sensor_msgs/msg/CameraInfo", 0)
        T = _base_from(reader, base_frame, image.header)
    if image.__msgtype__ == "sensor_msgs/msg/CompressedImage":
        depth = _compressed_depth(image, path, depth_topic)
    else:
        depth = _raw_depth(image)
    K = np.asarray(info.k, dtype=float).reshape(3, 3)
    height, width = depth.shape
    if (info.width, info.height) != (width, height):
        raise InputError(
            f"CameraInfo is {info.width}x{info.height}, the depth image {width}x{height}: they do not match"
        )
    return cloud_from_depth(depth, K, T), T


def write_bag_trajectory(
    path: str | Path,
    trajectory,
    joint_names: list[str],
    *,
    topic: str = "/planned_trajectory",
    frame_id: str = "",
    storage: str = "mcap",
) -> Path:
    """Write a ``Trajectory`` (t, q, qd, qdd) as one JointTrajectory message into a new ROS 2 bag folder at ``path``
    (``storage`` "mcap" or "sqlite3"). The bag is written beside ``path`` and renamed into place, so a failure leaves
    nothing."""
    import shutil
    import tempfile

    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():
        raise InputError(f"{path} exists: a bag is never overwritten")
    store = _typestore()
    types = store.types
    Time, Duration = types["builtin_interfaces/msg/Time"], types["builtin_interfaces/msg/Duration"]
    Header = types["std_msgs/msg/Header"]
    Point, JointTrajectory = (
        types["trajectory_msgs/msg/JointTrajectoryPoint"],
        types["trajectory_msgs/msg/JointTrajectory"],
    )
    points = []
    for t, q, qd, qdd in zip(trajectory.t, trajectory.q, trajectory.qd, trajectory.qdd):
        sec = int(np.floor(t))
        stamp = Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)
        f8 = np.float64
        points.append(
            Point(
                positions=q.astype(f8),
                velocities=qd.astype(f8),
                accelerations=qdd.astype(f8),
                effort=np.zeros(0),
                time_from_start=stamp,
            )
        )
    msg = JointTrajectory(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id=frame_id), joint_names=list(joint_names), points=points
    )
    if storage not in ("mcap", "sqlite3"):
        raise InputError(f"storage must be 'mcap' or 'sqlite3'; got {storage!r}")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    scratch = Path(tempfile.mkdtemp(prefix=".bag-", dir=path.parent))
    try:
        with Writer(scratch / "bag", version=9, storage_plugin=plugin) as writer:
            conn = writer.add_connection(topic, JointTrajectory.__msgtype__, typestore=store)
            writer.write(conn, 0, store.serialize_cdr(msg, JointTrajectory.__msgtype__))
        (scratch / "bag").rename(path)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return path


def read_bag_trajectory(
    path: str | Path, topic: str = "/planned_trajectory"
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(joint names, times (S,) s, positions (S, n)) of the first JointTrajectory on ``topic``."""
    with _reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise InputError(f"{path}: no topic '{topic}'; its topics: {sorted({c.topic for c in reader.connections})}")
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
            return list(msg.joint_names), t, np.array([p.positions for p in msg.points])
    raise InputError(f"{path}: '{topic}' has no message")
