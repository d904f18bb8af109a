"""Every message type the system exchanges, each declared once, typed and versioned.

Conventions:
- every message is a MessagePack map whose `type` field is "<Name>/<version>";
- `stamp_ns` is the sender's wall clock (ns since the epoch) when it was sent;
- requests carry an `id`; a reply carries the `id` of the request it answers;
- pixels are (u, v) = (column, row) in the frame they refer to, floats, origin top-left;
- world points are (x, y, z) in metres in the table frame: origin at the table centre on its
  surface, x to the right of the image, y away from the robot, z up;
- arrays travel as `Array` (dtype, shape, raw bytes).
Bump a class's version in its tag whenever its fields change meaning or shape.
"""

from __future__ import annotations

from typing import Literal, Optional, Union

import msgspec
import numpy as np

from schemas.codec import Array

Pixel = tuple[float, float]
Point3 = tuple[float, float, float]
BoxXYXY = tuple[float, float, float, float]


class Message(msgspec.Struct, kw_only=True, tag_field="type", forbid_unknown_fields=True):
    stamp_ns: int = 0


# --- generic --------------------------------------------------------------------------------


class ErrorReply(Message, kw_only=True, tag="ErrorReply/1"):
    """The reply to a request that could not be served: malformed, the handler failed, or the
    service is busy with another client's request (the orchestrator during a rollout)."""

    id: str  # the request's id, "" when it could not be read from the payload
    service: str
    reason: str
    kind: Literal["malformed", "failed", "busy"] = "failed"


class Ping(Message, kw_only=True, tag="Ping/1"):
    id: str
    text: str = ""


class Pong(Message, kw_only=True, tag="Pong/1"):
    id: str
    service: str
    text: str = ""
    info: dict[str, str] = {}  # what the process runs: version, commit, the sha256 of its weights (provenance)


# --- camera ---------------------------------------------------------------------------------


class Intrinsics(msgspec.Struct, forbid_unknown_fields=True):
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


class FrameRequest(Message, kw_only=True, tag="FrameRequest/1"):
    id: str
    min_state_seq: int = 0  # simulated source: render a world state at least this new
    epoch: str = ""  # simulated source: of this motion epoch (a restarted motion's world is another one)


class CameraFrame(Message, kw_only=True, tag="CameraFrame/1"):
    """One RGB-D frame. Depth is along the optical axis, 0 where unknown: float32 metres, or
    uint16 counts of `depth_unit` metres (2 bytes a pixel, not 4: services/sensing/frames.py);
    `depth_m()` gives metres either way. A grey image travels as one channel; `image()` gives
    three either way."""

    id: str = ""  # the FrameRequest it answers, "" for a streamed frame
    seq: int
    rgb: Array  # H x W x 3 uint8, or H x W x 1 from a grey camera (the PhoXi's texture)
    depth: Array  # H x W float32 metres, or uint16 counts of depth_unit
    intrinsics: Intrinsics
    camera_pose: list[list[float]]  # 4 x 4 world_from_camera (camera: x right, y down, z forward)
    source: str = ""  # "mujoco", "files:<path>", a camera serial
    depth_unit: float = 0.0  # metres per count of a uint16 depth; 0 with float32 metres
    digest: str = ""  # the frame's content hash (services/sensing/frames.py), "" when not computed
    # wall clock (ns since the epoch) when the camera was triggered for this frame: its exposure
    # began no earlier (stamp_ns is when it was sent); 0 when unknown (a rendered or file frame,
    # a recording made before the field). Not part of the digest: the same pixels are the same frame.
    captured_ns: int = 0

    def image(self) -> "np.ndarray":
        """H x W x 3 uint8: the colour image, or a grey camera's one channel in all three (a
        read-only view when it travels as three)."""
        a = self.rgb.numpy()
        return np.repeat(a, 3, axis=2) if a.shape[-1] == 1 else a

    def depth_m(self) -> "np.ndarray":
        """The depth in metres, float32 (a read-only view when it travels as metres)."""
        d = self.depth.numpy()
        return d if self.depth_unit == 0.0 else d.astype(np.float32) * np.float32(self.depth_unit)

    def ref(self) -> "FrameRef":
        """This frame by reference (it must carry its digest)."""
        if not self.digest:
            raise ValueError(f"frame {self.seq} has no digest: send it inline")
        return FrameRef(seq=self.seq, digest=self.digest)


class FrameRef(Message, kw_only=True, tag="FrameRef/1"):
    """A camera frame by reference: its sensing sequence number and content digest. Perception
    services resolve it from the frames sensing replied on the bus (services/bus/frames.py), so
    a frame travels, and is recorded, once however many requests use it."""

    seq: int
    digest: str


# a perception request's frame: by reference (the orchestrator's) or inline (tools, old recordings)
FrameOrRef = Union[CameraFrame, FrameRef]


# --- detection ------------------------------------------------------------------------------


class Box(msgspec.Struct, forbid_unknown_fields=True):
    cls: Literal["endpoint", "knot"]
    box: BoxXYXY  # x0, y0, x1, y1 in pixels
    score: float


class DetectRequest(Message, kw_only=True, tag="DetectRequest/1"):
    id: str
    frame: FrameOrRef
    threshold: Optional[float] = None  # None: the service's operating threshold


class DetectResult(Message, kw_only=True, tag="DetectResult/1"):
    id: str
    frame_seq: int
    boxes: list[Box]
    threshold: float
    # knot boxes scored below the threshold, down to the service's possible-knot floor: too
    # doubtful to act on, but a knot trace through one of them is uncertain
    possible_knots: list[Box] = []


# --- tracing --------------------------------------------------------------------------------

TraceStatus = Literal["TRACE_CERTAIN", "TRACE_UNCERTAIN", "TRACE_OFF_CABLE"]


class TraceRequest(Message, kw_only=True, tag="TraceRequest/1"):
    id: str
    frame: FrameOrRef
    start: Pixel
    mode: Literal["knot", "endpoint", "cable"]
    targets: list[Box] = []  # knot and cable mode: stop on entering one of these
    possible_knots: list[Box] = []  # knot mode: a best path through one of these is uncertain


class TraceResult(Message, kw_only=True, tag="TraceResult/1"):
    id: str
    status: TraceStatus
    paths: list[list[Pixel]]  # every final candidate path, best first
    best: int  # index into paths of the chosen one, -1 when none
    end_box: BoxXYXY  # box fitted to the end points of all final paths
    target: int = -1  # knot mode: index of the target box the best path entered
    length_m: float = 0.0  # length of the best path along the cable
    reason: str = ""


# --- cage-pinch -----------------------------------------------------------------------------

NetworkStatus = Literal["NETWORK_CERTAIN", "NETWORK_UNCERTAIN"]


class CagePinchRequest(Message, kw_only=True, tag="CagePinchRequest/1"):
    id: str
    frame: FrameOrRef
    crop_box: BoxXYXY  # the knot's box, pixels
    trace_tail: list[Pixel]  # the trace's last points, entering the knot
    want_heatmaps: bool = False
    members: int = 0  # ensemble members to combine, first N; 0: all (1: the -U ablation)


class CagePinchResult(Message, kw_only=True, tag="CagePinchResult/1"):
    id: str
    status: NetworkStatus
    cage: Pixel
    pinch: Pixel
    cage_score: float
    pinch_score: float
    kappa: float
    heatmaps: Optional[Array] = None  # 2 x h x w float32 (cage, pinch) over crop_box


# --- motion primitives (world frame) --------------------------------------------------------

Arm = Literal["left", "right"]


class MotionCommand(Message, kw_only=True):
    """What every primitive (and ResetWorld) carries besides its own fields: `epoch`, the motion
    service's epoch the command was planned in (its reset's reply gave it). A motion service
    started since then (a restart after a crash) holds another world and refuses the command;
    "" is served by any (a client that never reset)."""

    epoch: str = ""


class CagePinchDilation(MotionCommand, kw_only=True, tag="CagePinchDilation/1"):
    """Cage one point, pinch another, pull apart to `separation_m` with the wrist's sinusoidal
    motion, then lay the cable down forward."""

    id: str
    cage: Point3
    pinch: Point3
    separation_m: float  # final distance between the grippers
    cage_arm: Optional[Arm] = None  # None: the motion service picks by reach
    lift_m: float = 0.03
    wrist_amplitude_rad: float = 0.35
    wrist_frequency_hz: float = 3.0
    layout_forward_m: float = 0.15


class PartialCagePinchDilation(MotionCommand, kw_only=True, tag="PartialCagePinchDilation/1"):
    """Like CagePinchDilation but pulled only `extra_m` beyond the starting separation."""

    id: str
    cage: Point3
    pinch: Point3
    extra_m: float = 0.05
    cage_arm: Optional[Arm] = None
    lift_m: float = 0.03


class ReidemeisterMove(MotionCommand, kw_only=True, tag="ReidemeisterMove/1"):
    """Grasp near both ends, lift up and out into a large U, lay it out in a wide U (SGTM 2.0).
    `layout` False is SGTM 1.0's move: pulled apart low over the table (`lift_m` as low as
    2 cm) and let go where the arms stand."""

    id: str
    left_grasp: Point3
    right_grasp: Point3
    lift_m: float = 0.35
    spread_m: float = 0.9
    layout: bool = True


class IncrementalReidemeisterStage(MotionCommand, kw_only=True, tag="IncrementalReidemeisterStage/1"):
    """One stage of a Reidemeister move cut into `n_stages`; the policy looks between stages.
    Stage 0 grasps; the last stage lays the cable out and releases."""

    id: str
    left_grasp: Point3
    right_grasp: Point3
    stage: int
    n_stages: int = 4
    lift_m: float = 0.35
    spread_m: float = 0.9


class Exposure(MotionCommand, kw_only=True, tag="Exposure/1"):
    """Pull a segment that leaves the workspace toward `target`."""

    id: str
    grasp: Point3
    target: Point3
    arm: Optional[Arm] = None


class CageCageDilation(MotionCommand, kw_only=True, tag="CageCageDilation/1"):
    """SGTM 1.0's untangling: both grippers cage the cable (it slides through both), lift and
    pull apart to `separation_m`, lay it down where they stand."""

    id: str
    a: Point3
    b: Point3
    separation_m: float
    lift_m: float = 0.03


class Shake(MotionCommand, kw_only=True, tag="Shake/1"):
    """SGTM 1.0's randomized reset: pinch the cable at `grasp`, lift it, shake it in `cycles`
    horizontal strokes of `amplitude_m` in directions drawn from `seed`, lay it down at
    `place` and let go."""

    id: str
    grasp: Point3
    place: Point3
    lift_m: float = 0.30
    amplitude_m: float = 0.06
    frequency_hz: float = 2.0
    cycles: int = 4
    seed: int = 0
    arm: Optional[Arm] = None


class PhysicalTrace(MotionCommand, kw_only=True, tag="PhysicalTrace/1"):
    """SGTM 1.0's termination check: the cable run through a cage from one end to the other.
    One gripper pinches it at `hold` (by an endpoint), the other cages it at `cage` (a little
    further along) and stays; the pinching gripper pulls the cable through the cage in strokes
    of `stroke_m` away from it, taking a new hold just behind the cage between strokes. A knot
    cannot pass the cage's jaws and stops the trace there; the other end passing through is
    the end of the cable."""

    id: str
    hold: Point3
    cage: Point3
    stroke_m: float = 0.30
    max_strokes: int = 12
    speed_m_s: float = 0.10


class SlideOutcome(msgspec.Struct, forbid_unknown_fields=True):
    """How a PhysicalTrace ended: a knot caught at the cage, the far end through, or neither
    (the strokes ran out, a grasp missed)."""

    length_m: float  # how much cable was pulled through the cage
    stopped: bool  # a knot was caught at the cage
    reached_end: bool  # the cable's far end passed through the cage
    point: Point3  # where the cage stood


class EmergencyStop(Message, kw_only=True, tag="EmergencyStop/1"):
    """Stop every motion now and refuse every command until released (`sgtm stop`; `release`
    True: `sgtm stop --release`). Every motion backend obeys it."""

    reason: str = ""
    release: bool = False
    sender: str = ""


class MotionHalted(Message, kw_only=True, tag="MotionHalted/1"):
    """The motion service's answer to an EmergencyStop: halted (the arms stopped where they
    were; `during_motion` when one was running) or, for a release, moving again."""

    stop_stamp_ns: int  # the EmergencyStop's stamp: halted_ns - stop_stamp_ns is the latency
    halted_ns: int
    halted: bool
    during_motion: bool = False
    backend: str = ""
    detail: str = ""


class ResetPending(Message, kw_only=True, tag="ResetPending/1"):
    """A real cell's reset waits for an operator (`--confirm-reset bus`): the arms are home,
    the cable is to be laid out for (tier, seed); repeated every few seconds until answered.
    `sgtm run` prompts for it on its terminal and answers with a ResetConfirmed."""

    id: str  # the ResetWorld's id
    tier: int
    seed: int
    timeout_s: float  # how long the motion service waits before it fails the reset


class ResetConfirmed(Message, kw_only=True, tag="ResetConfirmed/1"):
    """An operator's answer to a ResetPending: the cable is laid out (or not: `confirmed` False)."""

    id: str  # the ResetWorld's id
    confirmed: bool = True
    sender: str = ""


class ResetWorld(MotionCommand, kw_only=True, tag="ResetWorld/1"):
    """Reset the (simulated) world to the initial state of (tier, seed)."""

    id: str
    tier: int
    seed: int


PrimitiveCommand = Union[
    CagePinchDilation,
    PartialCagePinchDilation,
    ReidemeisterMove,
    IncrementalReidemeisterStage,
    Exposure,
    CageCageDilation,
    Shake,
    PhysicalTrace,
    ResetWorld,
]


class PrimitiveResult(Message, kw_only=True, tag="PrimitiveResult/1"):
    id: str
    primitive: str  # the command's type, e.g. "CagePinchDilation/1"
    status: Literal["ok", "error"]
    reason: str = ""  # why it was refused or failed
    robot_time_s: float = 0.0  # duration of the motion at the robot's speeds
    grasped: list[bool] = []  # per grasp attempted, whether it closed on cable
    state_seq: int = 0  # the SimState published after this motion (simulated backend)
    epoch: str = ""  # the motion service's epoch: one per process start (MotionCommand.epoch)
    slide: Optional[SlideOutcome] = None  # a PhysicalTrace's outcome


# --- world state and ground truth (simulation) ----------------------------------------------


class SimState(Message, kw_only=True, tag="SimState/1"):
    """The simulated world's state after a motion: enough for sensing to render it."""

    seq: int
    sim_time_s: float
    tier: int
    seed: int
    cable: Array  # N x 3 float64 vertex positions, world frame
    state: dict[str, Array]  # everything World.set_state needs to restore the world exactly
    render_seed: int = 0  # lighting / noise variation of the scene
    epoch: str = ""  # the motion process that published it (PrimitiveResult.epoch)


class RobotState(Message, kw_only=True, tag="RobotState/1"):
    """The robot after a motion, as every backend reports it (`motion/robot`): the YuMi's
    joints (rad; per arm in chain order 1, 2, 7, 3, 4, 5, 6, services/robot/yumi.py), the
    grippers' opening, the tool poses in the table frame (quaternions w first), the robot's
    clock. The simulation's joints come from IK of its grippers' poses; `joints_valid[a]` is
    False where that arm's pose has no IK solution within limits (its joints are then the
    last solved, or zeros)."""

    seq: int                    # the SimState / motion step it belongs to
    time_s: float               # the robot's clock: simulated seconds in the sim
    joint_names: list[str]      # 14: left arm's 7 then right arm's 7
    joints: list[float]
    joints_valid: tuple[bool, bool]
    gripper_width_m: tuple[float, float]  # left, right: between the finger pads
    gripper_mode: tuple[str, str]         # "open", "pinch", "cage"
    tool_pos: tuple[Point3, Point3]
    tool_quat: tuple[tuple[float, float, float, float], tuple[float, float, float, float]]


class KnotTruth(msgspec.Struct, forbid_unknown_fields=True):
    kind: Literal["overhand", "figure8", "other"]
    arc: tuple[int, int]  # vertex index range along the cable
    cage: Point3
    pinch: Point3
    box_px: BoxXYXY = (0.0, 0.0, 0.0, 0.0)
    cage_px: Pixel = (0.0, 0.0)
    pinch_px: Pixel = (0.0, 0.0)


class GroundTruth(Message, kw_only=True, tag="GroundTruth/1"):
    """Evaluation only: the policy and perception never read this."""

    seq: int
    sim_time_s: float
    knots: int
    knots_agreed: bool  # every closure of the centre line gave the same count
    knot_list: list[KnotTruth]
    endpoints: list[Point3]
    endpoints_px: list[Pixel] = []
    endpoints_visible: list[bool] = []
    outside_workspace: float = 0.0  # share of the cable off the reachable workspace
    untangled: bool = False
    epoch: str = ""  # the motion process that published it (PrimitiveResult.epoch)


# --- policy ---------------------------------------------------------------------------------


class Uncertainty(msgspec.Struct, forbid_unknown_fields=True):
    trace: Optional[TraceStatus] = None
    network: Optional[NetworkStatus] = None
    observation: Optional[str] = None  # e.g. "knot seen at waypoint 2"


class PolicyDecision(Message, kw_only=True, tag="PolicyDecision/1"):
    step: int
    branch: str  # e.g. "no-endpoint:exposure", "certain:cage-pinch"
    primitive: str  # the command type sent, "" for DONE / none
    uncertainty: Uncertainty = msgspec.field(default_factory=Uncertainty)
    detail: str = ""
    robot_time_s: float = 0.0
    knot_box: Optional[BoxXYXY] = None  # the knot the action is aimed at, pixels of the step's frame
    knots_seen: int = -1  # knots the detector boxed at its threshold in the step's view (-1: not told)


RolloutState = Literal["starting", "running", "done", "timeout", "error", "stuck", "cut"]
FailureMode = Literal["A", "B", "C", "D"]  # the paper's: timeout, off workspace, false DONE, system


class RolloutStatus(Message, kw_only=True, tag="RolloutStatus/1"):
    id: str = ""  # the RunRollout it reports on, so a client follows only its own rollout
    cell: str
    tier: int
    seed: int
    policy: str
    state: RolloutState
    step: int = 0
    robot_time_s: float = 0.0
    wall_time_s: float = 0.0
    detail: str = ""


class RunRollout(Message, kw_only=True, tag="RunRollout/1"):
    """Ask the orchestrator for one rollout: reset the world to (tier, seed), untangle."""

    id: str
    tier: int
    seed: int
    policy: str = "sgtm2"
    time_limit_s: float = 900.0  # robot time
    perception_charge_s: float = 1.0  # robot time charged per perception call
    max_steps: int = 0  # 0: no limit but time; N: cut the rollout after N steps (tests)
    settings: dict[str, Union[bool, int, float, str]] = {}  # the policy's settings changed from its defaults


class StepRecord(msgspec.Struct, forbid_unknown_fields=True):
    step: int
    branch: str
    primitives: list[str]
    robot_time_s: float  # this step's robot time: motions plus perception charges
    wall_time_s: float


class RolloutReport(Message, kw_only=True, tag="RolloutReport/1"):
    """One rollout's result, its metrics taken from the world's ground truth."""

    id: str
    cell: str
    tier: int
    seed: int
    policy: str
    state: RolloutState
    untangled: Optional[bool]  # None: unknown (no ground truth, as on the real cell)
    done: bool
    knots_initial: int
    knots_over_time: list[tuple[float, int]]  # (robot time s, knots) after each motion
    robot_time_s: float
    wall_time_s: float
    actions: int  # primitives executed, the reset not counted
    failure_mode: Optional[FailureMode] = None
    done_time_s: Optional[float] = None
    steps: list[StepRecord] = []
    calls: dict[str, int] = {}  # requests sent per service
    detail: str = ""
    settings: dict[str, Union[bool, int, float, str]] = {}  # the policy's settings changed from its defaults
    provenance: dict[str, dict[str, str]] = {}  # per service (and the orchestrator): what it ran (Pong.info)
    ground_truth: bool = True  # False: nothing published motion/truth (a real cell); knots and untangled unknown


ALL_MESSAGES: tuple[type[Message], ...] = (
    ErrorReply,
    Ping,
    Pong,
    FrameRequest,
    CameraFrame,
    FrameRef,
    DetectRequest,
    DetectResult,
    TraceRequest,
    TraceResult,
    CagePinchRequest,
    CagePinchResult,
    CagePinchDilation,
    PartialCagePinchDilation,
    ReidemeisterMove,
    IncrementalReidemeisterStage,
    Exposure,
    CageCageDilation,
    Shake,
    PhysicalTrace,
    ResetWorld,
    EmergencyStop,
    MotionHalted,
    ResetPending,
    ResetConfirmed,
    PrimitiveResult,
    SimState,
    RobotState,
    GroundTruth,
    PolicyDecision,
    RolloutStatus,
    RunRollout,
    RolloutReport,
)

BY_TAG: dict[str, type[Message]] = {m.__struct_config__.tag: m for m in ALL_MESSAGES}

AnyMessage = Union[ALL_MESSAGES]  # type: ignore[valid-type]
