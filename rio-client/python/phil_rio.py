"""phil for Python (RobotPy) robot code: a thin ctypes binding over libphilrio's C ABI.

    import phil_rio, wpilib
    phil = phil_rio.Phil()
    phil.start(1234)                                   # robotInit; co-processor 10.12.34.11:5808
    phil.feed_differential(wpilib.Timer.getFPGATimestamp(), yaw_rad, yaw_rate_rad_s,
                           left_m, right_m, left_mps, right_mps)   # robotPeriodic
    p = phil.get_pose()                                # None until a pose arrived
    if p: estimator.addVisionMeasurement(Pose2d(p.x, p.y, Rotation2d(p.yaw)),
                                         p.timestamp_s, p.std_devs)

Units are SI, field frame as in WPILib. The feed calls take the FPGA time the reads were taken
(``wpilib.Timer.getFPGATimestamp()``) and pose times come back on that clock; the library learns
the FPGA <-> CLOCK_MONOTONIC offset from the feed calls (see phil_rio.h). ``feed_*`` never raise:
they return the C code (``OK``, ``QUEUE_FULL`` or a negative ``ERR_*``; ``last_error()`` says
why). ``start`` raises ``PhilError`` (bad team, bad address, started twice, closed).

The library is found through ``$PHIL_RIO_LIB``, next to this file, in ``/home/lvuser/phil/lib``
(roboRIO) or ``/home/systemcore/phil/lib`` (SystemCore), where ``deploy/rio.sh`` puts it, or on
the loader's path.

Without the library (a desktop simulation, a robot it was not deployed to) nothing raises: the
first ``Phil()`` prints one warning to stderr, ``available()`` is False, ``start`` does nothing,
the ``feed_*`` calls return ``ERR_NO_LIBRARY``, ``get_pose()`` and ``status()`` return None, and
the robot program keeps running without phil.
"""

import ctypes
import math
import os
import sys
import time
from ctypes import POINTER, byref, c_char_p, c_double, c_int32, c_size_t, c_uint32, c_uint64, c_int64
from typing import NamedTuple, Optional, Tuple

ABI_VERSION = 2
MAX_MODULES = 4

OK = 0
QUEUE_FULL = 1
ERR_NULL = -1
ERR_BAD_TEAM = -2
ERR_CONFIG = -3
ERR_IO = -4
ERR_ALREADY_STARTED = -5
ERR_NOT_STARTED = -6
ERR_CLOSED = -7
ERR_REJECTED = -8
ERR_NO_POSE = -9
ERR_BAD_ARG = -10
ERR_PANIC = -11
ERR_ABI = -12
ERR_NO_LIBRARY = -13
"""Never from the library: it could not be loaded (phil is off, the robot program runs on)."""

_NAMES = {
    OK: "PHIL_OK",
    QUEUE_FULL: "PHIL_QUEUE_FULL",
    ERR_NULL: "PHIL_ERR_NULL",
    ERR_BAD_TEAM: "PHIL_ERR_BAD_TEAM",
    ERR_CONFIG: "PHIL_ERR_CONFIG",
    ERR_IO: "PHIL_ERR_IO",
    ERR_ALREADY_STARTED: "PHIL_ERR_ALREADY_STARTED",
    ERR_NOT_STARTED: "PHIL_ERR_NOT_STARTED",
    ERR_CLOSED: "PHIL_ERR_CLOSED",
    ERR_REJECTED: "PHIL_ERR_REJECTED",
    ERR_NO_POSE: "PHIL_ERR_NO_POSE",
    ERR_BAD_ARG: "PHIL_ERR_BAD_ARG",
    ERR_PANIC: "PHIL_ERR_PANIC",
    ERR_ABI: "PHIL_ERR_ABI",
    ERR_NO_LIBRARY: "PHIL_ERR_NO_LIBRARY",
}

IMU_YAW, IMU_RATE, IMU_ACCEL, IMU_TEMPERATURE = 1, 2, 4, 8
DRIVE_DIFFERENTIAL, DRIVE_MODULES, DRIVE_CHASSIS_SPEEDS = 1, 2, 3


class _Config(ctypes.Structure):
    _fields_ = [
        ("team", c_uint32),
        ("queue_capacity", c_uint32),
        ("sync_interval_ms", c_uint32),
        ("pose_timeout_ms", c_uint32),
        ("coproc_addr", c_char_p),
        ("bind_addr", c_char_p),
        ("team_key", c_char_p),
    ]


class _Imu(ctypes.Structure):
    _fields_ = [
        ("valid", c_uint32),
        ("yaw_rad", c_double),
        ("rate_rad_s", c_double * 3),
        ("accel_m_s2", c_double * 3),
        ("temperature_c", c_double),
    ]


class _Module(ctypes.Structure):
    _fields_ = [("distance_m", c_double), ("angle_rad", c_double), ("speed_mps", c_double)]


class _Drive(ctypes.Structure):
    _fields_ = [
        ("kind", c_uint32),
        ("module_count", c_uint32),
        ("left_m", c_double),
        ("right_m", c_double),
        ("left_mps", c_double),
        ("right_mps", c_double),
        ("vx_mps", c_double),
        ("vy_mps", c_double),
        ("omega_rad_s", c_double),
        ("modules", _Module * MAX_MODULES),
    ]


class _Pose(ctypes.Structure):
    _fields_ = [
        ("x_m", c_double),
        ("y_m", c_double),
        ("yaw_rad", c_double),
        ("covariance", c_double * 9),
        ("std_x_m", c_double),
        ("std_y_m", c_double),
        ("std_yaw_rad", c_double),
        ("vx_mps", c_double),
        ("vy_mps", c_double),
        ("omega_rad_s", c_double),
        ("timestamp_fpga_s", c_double),
        ("t_robot_us", c_uint64),
        ("age_us", c_uint64),
        ("received_robot_us", c_uint64),
        ("published_robot_us", c_uint64),
        ("seq", c_uint32),
        ("flags", c_uint32),
    ]


class _Status(ctypes.Structure):
    _fields_ = [
        ("connected", c_int32),
        ("clock_synced", c_int32),
        ("offset_us", c_int64),
        ("offset_uncertainty_us", c_uint32),
        ("rtt_us", c_uint32),
        ("drift_ppm", c_double),
        ("samples_queued", c_uint64),
        ("samples_dropped", c_uint64),
        ("samples_rejected", c_uint64),
        ("datagrams_sent", c_uint64),
        ("send_errors", c_uint64),
        ("poses_received", c_uint64),
        ("poses_lost", c_uint64),
        ("clock_resets", c_uint32),
        ("datagrams_rejected", c_uint32),
        ("fpga_stamps_rejected", c_uint64),
        ("fusion_inputs_rejected", c_uint64),
        ("fusion_inputs_late", c_uint64),
        ("fusion_vision_accepted", c_uint64),
        ("fusion_vision_rejected", c_uint64),
        ("fusion_rebaselines", c_uint64),
        ("fusion_recoveries", c_uint64),
        ("fusion_resumed", c_uint32),
        ("_reserved", c_uint32),
    ]


class _Vision(ctypes.Structure):
    _fields_ = [
        ("t_us", c_uint64),
        ("camera_id", c_uint32),
        ("tags_used", c_uint32),
        ("x_m", c_double),
        ("y_m", c_double),
        ("yaw_rad", c_double),
        ("covariance", c_double * 9),
        ("ambiguity", c_double),
    ]


class Pose(NamedTuple):
    """The fused pose, WPILib-shaped: metres, radians, FPGA seconds."""

    x: float
    y: float
    yaw: float
    timestamp_s: float
    """The instant the pose describes, FPGA clock (NaN if nothing was fed with an FPGA time)."""
    std_devs: Tuple[float, float, float]
    covariance: Tuple[float, ...]
    vx: float
    vy: float
    omega: float
    t_robot_us: int
    age_s: float
    seq: int
    flags: int


class PhilError(RuntimeError):
    def __init__(self, code: int, message: str):
        super().__init__(f"{message} ({error_name(code)})")
        self.code = code


_LIB_FILE = {"win32": "philrio.dll", "darwin": "libphilrio.dylib"}.get(sys.platform, "libphilrio.so")


def _find_library() -> str:
    env = os.environ.get("PHIL_RIO_LIB")
    if env:
        return env
    here = os.path.dirname(os.path.abspath(__file__))
    for d in (here, "/home/lvuser/phil/lib", "/home/systemcore/phil/lib"):
        p = os.path.join(d, _LIB_FILE)
        if os.path.exists(p):
            return p
    return _LIB_FILE


def _load(path: str) -> ctypes.CDLL:
    lib = ctypes.CDLL(path)
    vp = ctypes.c_void_p
    sig = {
        "phil_abi_version": (c_uint32, []),
        "phil_abi_check": (c_int32, [c_uint32] + [c_size_t] * 6),
        "phil_now_us": (c_uint64, []),
        "phil_client_new": (vp, []),
        "phil_client_free": (None, [vp]),
        "phil_config_init": (c_int32, [POINTER(_Config), c_uint32]),
        "phil_start": (c_int32, [vp, POINTER(_Config)]),
        "phil_close": (c_int32, [vp]),
        "phil_feed": (c_int32, [vp, c_uint64, POINTER(_Imu), POINTER(_Drive)]),
        "phil_feed_fpga": (c_int32, [vp, c_double, POINTER(_Imu), POINTER(_Drive)]),
        "phil_set_pose": (c_int32, [vp, c_uint64, c_double, c_double, c_double]),
        "phil_set_pose_fpga": (c_int32, [vp, c_double, c_double, c_double, c_double]),
        "phil_start_recording": (c_int32, [vp, c_char_p]),
        "phil_stop_recording": (c_int32, [vp]),
        "phil_feed_vision": (c_int32, [vp, POINTER(_Vision)]),
        "phil_latest_pose": (c_int32, [vp, POINTER(_Pose)]),
        "phil_status": (c_int32, [vp, POINTER(_Status)]),
        "phil_error_name": (c_char_p, [c_int32]),
        "phil_last_error": (c_size_t, [ctypes.c_char_p, c_size_t]),
    }
    for name, (res, args) in sig.items():
        f = getattr(lib, name)
        f.restype = res
        f.argtypes = args
    rc = lib.phil_abi_check(
        ABI_VERSION,
        ctypes.sizeof(_Config),
        ctypes.sizeof(_Imu),
        ctypes.sizeof(_Drive),
        ctypes.sizeof(_Pose),
        ctypes.sizeof(_Status),
        ctypes.sizeof(_Vision),
    )
    if rc != OK:
        raise PhilError(rc, _last_error(lib))
    return lib


def _last_error(lib) -> str:
    n = lib.phil_last_error(None, 0)
    buf = ctypes.create_string_buffer(n + 1)
    lib.phil_last_error(buf, n + 1)
    return buf.value.decode("utf-8", "replace")


_lib = None
_load_error: Optional[str] = None


def _try_lib() -> Optional[ctypes.CDLL]:
    """The library, or None if it cannot be loaded (said once on stderr, then remembered)."""
    global _lib, _load_error
    if _lib is None and _load_error is None:
        path = _find_library()
        try:
            _lib = _load(path)
        except (OSError, AttributeError, PhilError) as e:
            _load_error = (
                f"phil: native library {path!r} not loaded ({e}); phil is disabled: feeds return "
                "ERR_NO_LIBRARY and get_pose() returns None. On a robot, deploy it with "
                "deploy/rio.sh (or set PHIL_RIO_LIB); in simulation, build it for this computer."
            )
            print("WARNING: " + _load_error, file=sys.stderr, flush=True)
    return _lib


def available() -> bool:
    """True if the native library is loaded (loading it now if need be)."""
    return _try_lib() is not None


def lib() -> ctypes.CDLL:
    """The loaded library (loaded and ABI-checked on first use); raises ``PhilError``
    (``ERR_NO_LIBRARY``) if there is none. The ``Phil`` class never raises for that."""
    found = _try_lib()
    if found is None:
        raise PhilError(ERR_NO_LIBRARY, _load_error or "phil: no library")
    return found


def error_name(code: int) -> str:
    found = _try_lib()
    if found is None:
        return _NAMES.get(code, "PHIL_ERR_UNKNOWN")
    return found.phil_error_name(code).decode()


def last_error() -> str:
    """Why the last call on this thread failed."""
    found = _try_lib()
    if found is None:
        return _load_error or ""
    return _last_error(found)


def now_us() -> int:
    """The library's robot clock (CLOCK_MONOTONIC, µs)."""
    found = _try_lib()
    if found is None:
        return time.monotonic_ns() // 1000  # CLOCK_MONOTONIC on Linux, as the library's
    return found.phil_now_us()


def _gyro(yaw_rad: float, yaw_rate_rad_s: float, accel=None) -> Optional[_Imu]:
    imu = _Imu()
    if not math.isnan(yaw_rad):
        imu.valid |= IMU_YAW
        imu.yaw_rad = yaw_rad
    if not math.isnan(yaw_rate_rad_s):
        imu.valid |= IMU_RATE
        imu.rate_rad_s[2] = yaw_rate_rad_s
    if accel is not None:
        ax, ay, az = accel
        if not (math.isnan(ax) or math.isnan(ay) or math.isnan(az)):
            imu.valid |= IMU_ACCEL
            imu.accel_m_s2[0], imu.accel_m_s2[1], imu.accel_m_s2[2] = ax, ay, az
    return imu if imu.valid else None


class Phil:
    """One phil client: ``start`` in robotInit, ``feed_*`` in robotPeriodic, ``get_pose``."""

    def __init__(self):
        self._drive = _Drive()
        self._pose = _Pose()
        self._lib = _try_lib()
        self._c = None
        if self._lib is None:
            return  # no library: an inert client (see the module notes)
        self._c = self._lib.phil_client_new()
        if not self._c:
            raise MemoryError("phil: could not allocate the native client")

    def __del__(self):
        c, self._c = getattr(self, "_c", None), None
        if c:
            self._lib.phil_client_free(c)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def start(self, team: int, coproc_addr: Optional[str] = None, team_key: Optional[str] = None) -> None:
        """Starts talking to team ``team``'s co-processor (10.TE.AM.11:5808, or "HOST[:PORT]"),
        with the co-processor's ``team_key`` passphrase if it has one. Without the library: does
        nothing."""
        if self._lib is None:
            return
        if not 0 <= team <= 0xFFFFFFFF:
            raise PhilError(ERR_BAD_TEAM, f"phil: team number {team} is not valid: FRC team numbers are 1..=25599")
        cfg = _Config()
        self._lib.phil_config_init(byref(cfg), team)
        if coproc_addr is not None:
            cfg.coproc_addr = coproc_addr.encode()
        if team_key is not None:
            cfg.team_key = team_key.encode()
        rc = self._lib.phil_start(self._c, byref(cfg))
        if rc != OK:
            raise PhilError(rc, last_error())

    def close(self) -> int:
        """Stops the client (idempotent); later calls return ``ERR_CLOSED``."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        return self._lib.phil_close(self._c)

    def feed_differential(self, fpga_s, yaw_rad, yaw_rate_rad_s, left_m, right_m, left_mps, right_mps,
                          accel=None) -> int:
        """One loop's reads, tank drive. NaN yaw or rate: not provided. ``accel``: the IMU's
        (x, y, z) specific force in the robot frame, m/s², gravity included (at rest z is about
        +9.81), as SystemCore's ``wpilib.OnboardIMU`` getAccelX/Y/Z give it; None or a NaN axis:
        no accelerometer reading."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        d = self._drive
        d.kind = DRIVE_DIFFERENTIAL
        d.left_m, d.right_m, d.left_mps, d.right_mps = left_m, right_m, left_mps, right_mps
        imu = _gyro(yaw_rad, yaw_rate_rad_s, accel)
        return self._lib.phil_feed_fpga(self._c, fpga_s, byref(imu) if imu else None, byref(d))

    def feed_chassis_speeds(self, fpga_s, yaw_rad, yaw_rate_rad_s, vx_mps, vy_mps, omega_rad_s, accel=None) -> int:
        """Robot-relative chassis speeds; ``accel`` as in ``feed_differential``."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        d = self._drive
        d.kind = DRIVE_CHASSIS_SPEEDS
        d.vx_mps, d.vy_mps, d.omega_rad_s = vx_mps, vy_mps, omega_rad_s
        imu = _gyro(yaw_rad, yaw_rate_rad_s, accel)
        return self._lib.phil_feed_fpga(self._c, fpga_s, byref(imu) if imu else None, byref(d))

    def feed_modules(self, fpga_s, yaw_rad, yaw_rate_rad_s, modules, accel=None) -> int:
        """Swerve / mecanum: ``modules`` is a sequence of (distance m, angle rad, speed m/s);
        ``accel`` as in ``feed_differential``."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        d = self._drive
        d.kind = DRIVE_MODULES
        d.module_count = len(modules)  # the library refuses 0 or more than MAX_MODULES
        for i, (dist, angle, speed) in enumerate(modules[:MAX_MODULES]):
            d.modules[i] = _Module(dist, angle, speed)
        imu = _gyro(yaw_rad, yaw_rate_rad_s, accel)
        return self._lib.phil_feed_fpga(self._c, fpga_s, byref(imu) if imu else None, byref(d))

    def feed_imu(self, fpga_s, yaw_rad, yaw_rate_rad_s, accel=None) -> int:
        """Only the IMU (gyro, and ``accel`` as in ``feed_differential``)."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        imu = _gyro(yaw_rad, yaw_rate_rad_s, accel)
        return self._lib.phil_feed_fpga(self._c, fpga_s, byref(imu) if imu else None, None)

    def reset_pose(self, fpga_s, x_m, y_m, yaw_rad) -> int:
        """"The robot is here now" (WPILib resetPosition), at an FPGA time."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        return self._lib.phil_set_pose_fpga(self._c, fpga_s, x_m, y_m, yaw_rad)

    def start_recording(self, label: str = "") -> int:
        """Asks the co-processor to start recording (its ``[record]`` must be enabled) into a new
        .wpilog named after ``label`` (e.g. in ``autonomousInit``). Never blocks."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        return self._lib.phil_start_recording(self._c, label.encode("utf-8"))

    def stop_recording(self) -> int:
        """Asks the co-processor to stop recording."""
        if self._lib is None:
            return ERR_NO_LIBRARY
        return self._lib.phil_stop_recording(self._c)

    def get_pose(self) -> Optional[Pose]:
        """The newest fused pose, or None (none yet, not started, closed: see ``last_error()``)."""
        if self._lib is None:
            return None
        p = self._pose
        if self._lib.phil_latest_pose(self._c, byref(p)) != OK:
            return None
        return Pose(
            p.x_m,
            p.y_m,
            p.yaw_rad,
            p.timestamp_fpga_s,
            (p.std_x_m, p.std_y_m, p.std_yaw_rad),
            tuple(p.covariance),
            p.vx_mps,
            p.vy_mps,
            p.omega_rad_s,
            p.t_robot_us,
            p.age_us / 1e6,
            p.seq,
            p.flags,
        )

    def status(self) -> Optional[dict]:
        """Connection, clock and counters as a dict, or None if not started or closed."""
        if self._lib is None:
            return None
        s = _Status()
        if self._lib.phil_status(self._c, byref(s)) != OK:
            return None
        return {name: getattr(s, name) for name, _ in _Status._fields_ if not name.startswith("_")}
