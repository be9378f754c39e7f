"""The one place that names MCAP topics, schema names, metadata keys, Parquet columns,
label-store tables and the schema version.

Everything that reads or writes KITE files imports its names from here, so a rename is a
one-line change and a version bump is visible in every file we write.
"""

from __future__ import annotations

SCHEMA_VERSION = "1.0.0"
"""Semantic version of the episode log + dataset layout. Bump the major on breaking changes."""

MCAP_PROFILE = "kite"
MCAP_LIBRARY = "kite-toolkit"

# ---------------------------------------------------------------------------------------------
# MCAP topics
# ---------------------------------------------------------------------------------------------


def topic_color(camera: str) -> str:
    """Colour frames of one camera (`foxglove.CompressedImage` jpeg or `foxglove.RawImage` rgb8)."""
    return f"/cameras/{camera}/color"


def topic_depth(camera: str) -> str:
    """Depth frames of one camera (`foxglove.RawImage` 16UC1, millimetres, 0 = invalid)."""
    return f"/cameras/{camera}/depth"


def topic_calibration(camera: str) -> str:
    """Intrinsics of one camera (`foxglove.CameraCalibration`)."""
    return f"/cameras/{camera}/calibration"


TOPIC_TF = "/tf"  # foxglove.FrameTransforms: world->camera extrinsics, world->end-effector
TOPIC_EE_POSE = "/robot/ee_pose"  # foxglove.PoseInFrame, frame_id = FRAME_WORLD
TOPIC_JOINTS = "/robot/joints"  # JSON, SCHEMA_JOINTS
TOPIC_GRIPPER = "/robot/gripper"  # JSON, SCHEMA_GRIPPER
TOPIC_WAYPOINTS = "/kite/waypoints"  # JSON, SCHEMA_WAYPOINT
TOPIC_INSTRUCTION = "/kite/instruction"  # JSON, SCHEMA_INSTRUCTION

CAMERA_TOPIC_PREFIX = "/cameras/"

# Foxglove well-known protobuf schema names (exact strings: viewers match on them).
FOXGLOVE_RAW_IMAGE = "foxglove.RawImage"
FOXGLOVE_COMPRESSED_IMAGE = "foxglove.CompressedImage"
FOXGLOVE_CAMERA_CALIBRATION = "foxglove.CameraCalibration"
FOXGLOVE_FRAME_TRANSFORMS = "foxglove.FrameTransforms"
FOXGLOVE_POSE_IN_FRAME = "foxglove.PoseInFrame"

# Our JSON-schema channels.
SCHEMA_JOINTS = "kite.JointState"
SCHEMA_GRIPPER = "kite.GripperState"
SCHEMA_WAYPOINT = "kite.WaypointMark"
SCHEMA_INSTRUCTION = "kite.Instruction"

# Frame ids used in /tf and PoseInFrame.
FRAME_WORLD = "world"
FRAME_EE = "ee"


def frame_camera(camera: str) -> str:
    """TF frame id of a camera's optical frame (OpenCV axes)."""
    return f"camera/{camera}"


# Image encodings written into foxglove.RawImage.encoding / CompressedImage.format.
ENCODING_RGB8 = "rgb8"
ENCODING_DEPTH_MM = "16UC1"
FORMAT_JPEG = "jpeg"

# MCAP metadata record names.
METADATA_EPISODE = "kite.episode"  # written at start; written again at the end with success
METADATA_KEYS = (
    "episode_id",
    "schema_version",
    "robot",
    "cameras",  # comma-separated camera names
    "grounding_camera",
    "task",  # pick | place | open | close | pick_place | semantic_grasp | ...
    "skills",  # comma-separated skill labels in execution order
    "instruction",
    "seed",
    "tier",
    "scene",  # JSON text describing the sampled scene
    "success",  # "true" | "false" | "" (not finished)
    "finished",  # "true" once the recorder closed the episode cleanly
)

# ---------------------------------------------------------------------------------------------
# Skills
# ---------------------------------------------------------------------------------------------

SKILLS = ("pick", "place", "open", "close")
"""Skill labels the tabletop library ships (each K = 1 waypoint, as in the paper)."""

SKILL_NUM_WAYPOINTS = {"pick": 1, "place": 1, "open": 1, "close": 1}

TASKS = ("pick", "place", "open", "close", "pick_place", "semantic_grasp")
"""Demo kinds `kite-record` knows; a task is a sequence of skills (semantic_grasp = pick)."""

TASK_SKILLS = {
    "pick": ("pick",),
    "place": ("pick", "place"),  # a place demo first grasps the object; only `place` is the target
    "open": ("open",),
    "close": ("close",),
    "pick_place": ("pick", "place"),
    "semantic_grasp": ("pick",),
}

# ---------------------------------------------------------------------------------------------
# Parquet datasets
# ---------------------------------------------------------------------------------------------

DATASET_GROUNDING_DIR = "grounding"
DATASET_SKILLS_DIR = "skills"
DATASET_MANIFEST = "manifest.json"
SPLITS = ("train", "val", "test")
DEFAULT_SPLIT_FRACTIONS = (0.8, 0.1, 0.1)

SOURCE_PROJECTED = "projected"  # keypoint = waypoint projected into the grounding camera
SOURCE_HUMAN = "human"  # keypoint placed by a labeler
SOURCE_CORRECTED = "corrected"  # projected keypoint moved by a labeler (replaces projected)
SOURCE_IMPORTED = "imported"  # from the original KITE code's folder layout
SOURCES = (SOURCE_PROJECTED, SOURCE_HUMAN, SOURCE_CORRECTED, SOURCE_IMPORTED)


class GroundingColumns:
    """Columns of `grounding/*.parquet`: one row per (image, instruction, keypoint)."""

    SAMPLE_ID = "sample_id"  # str, unique in the dataset
    EPISODE_ID = "episode_id"  # str; "" for images with no demo behind them
    SPLIT = "split"  # str in SPLITS
    IMAGE = "image"  # struct{bytes: binary PNG, path: str} (Hugging Face Image)
    DEPTH = "depth"  # struct{bytes: binary 16-bit PNG in mm, path: str}, null when unknown
    CAMERA = "camera"  # str
    WIDTH = "width"  # int32
    HEIGHT = "height"  # int32
    INTRINSICS = "intrinsics"  # list<float64>[9], row-major K
    T_WORLD_CAMERA = "T_world_camera"  # list<float64>[16], row-major, null when unknown
    INSTRUCTION = "instruction"  # str
    SKILL = "skill"  # str in SKILLS
    TASK = "task"  # str
    U = "u"  # float64 pixel column, pixel-centre convention of kite_data.geometry
    V = "v"  # float64 pixel row
    IN_FRAME = "in_frame"  # bool
    VISIBLE = "visible"  # bool (occlusion test against depth; True for human labels)
    SOURCE = "source"  # str in SOURCES
    LABELER = "labeler"  # str, "" for projected
    STEP = "step"  # int32, skill segment index in the episode
    FRAME_TIME_NS = "frame_time_ns"  # int64 log time of the frame in the episode
    SCHEMA_VERSION = "schema_version"  # str


class SkillColumns:
    """Columns of `skills/<skill>/*.parquet`: one row per demo (skill segment)."""

    SAMPLE_ID = "sample_id"
    EPISODE_ID = "episode_id"
    SPLIT = "split"
    SKILL = "skill"
    TASK = "task"
    STEP = "step"
    INSTRUCTION = "instruction"
    POINTS_XYZ = "points_xyz"  # list<float32>[N*3], world frame, metres
    POINTS_RGB = "points_rgb"  # list<uint8>[N*3]
    NUM_POINTS = "num_points"  # int32 N
    IMAGE = "image"  # grounding camera RGB, HF Image struct (PNG)
    DEPTH = "depth"  # grounding camera depth, 16-bit PNG mm, HF Image struct
    CAMERA = "camera"
    WIDTH = "width"
    HEIGHT = "height"
    INTRINSICS = "intrinsics"  # list<float64>[9]
    T_WORLD_CAMERA = "T_world_camera"  # list<float64>[16]
    U = "u"  # keypoint in the grounding camera
    V = "v"
    NUM_WAYPOINTS = "num_waypoints"  # int32 K
    WAYPOINT_POSITIONS = "waypoint_positions"  # list<float64>[K*3], world frame, metres
    WAYPOINT_QUATS = "waypoint_quats"  # list<float64>[K*4], xyzw
    WAYPOINT_GRIPPER = "waypoint_gripper"  # list<float64>[K], gripper width (m) at the waypoint
    SUCCESS = "success"  # bool
    SEED = "seed"  # int64
    TIER = "tier"  # int32
    SCHEMA_VERSION = "schema_version"


# ---------------------------------------------------------------------------------------------
# Label store (SQLite) — written by the annotator, read by kite-build-dataset
# ---------------------------------------------------------------------------------------------

LABELS_TABLE_ITEMS = "items"
LABELS_TABLE_LABELS = "labels"
LABELS_TABLE_HISTORY = "label_history"
