package org.philfrc.phil;

import java.lang.ref.Cleaner;
import java.lang.ref.Reference;

/**
 * phil for Java robot code: feed each loop's sensor reads, read the fused field pose back.
 *
 * <pre>{@code
 * private final Phil phil = new Phil();
 * public void robotInit() { phil.start(1234); }             // co-processor at 10.12.34.11:5808
 * public void robotPeriodic() {
 *   phil.feedDifferential(Timer.getFPGATimestamp(), gyro.getRotation2d().getRadians(),
 *       Math.toRadians(gyro.getRate()), left.getDistance(), right.getDistance(),
 *       left.getRate(), right.getRate());
 *   Phil.Pose p = phil.getPose();
 *   if (p != null) estimator.addVisionMeasurement(
 *       new Pose2d(p.x, p.y, new Rotation2d(p.yaw)), p.timestampSeconds,
 *       VecBuilder.fill(p.stdDevX, p.stdDevY, p.stdDevYaw));
 * }
 * }</pre>
 *
 * <p>Units are SI (metres, radians, seconds), field frame as in WPILib. Times are on the FPGA
 * clock ({@code Timer.getFPGATimestamp()}, seconds): pass the time the reads were taken. The
 * library runs on {@code CLOCK_MONOTONIC}, a different clock, and learns the offset between the
 * two from the feed calls (the smallest difference seen over the last 1–2 s: pass a timestamp
 * read just before the call, at least now and then), and reports pose times back on the FPGA
 * clock.
 *
 * <p>The feed calls never block, never throw and return a code ({@link #OK}, {@link
 * #QUEUE_FULL} or a negative {@code ERR_*}; {@link #lastError()} says why). {@link #start} throws
 * {@link PhilException} for a bad team number or address, or when called twice. After {@link
 * #close()} every call returns {@link #ERR_CLOSED}. Safe to use from several threads.
 *
 * <p>Without the native library (a desktop simulation on a platform the vendordep has no build
 * for, or a broken deploy) the class still loads: it prints one warning to stderr, {@link
 * #isAvailable()} is false, {@link #start} does nothing, the feed calls return {@link
 * #ERR_NO_LIBRARY}, {@link #getPose()} and {@link #getStatus()} return null, and the robot
 * program keeps running without phil.
 */
public final class Phil implements AutoCloseable {
  public static final int OK = 0;
  public static final int QUEUE_FULL = 1;
  public static final int ERR_NULL = -1;
  public static final int ERR_BAD_TEAM = -2;
  public static final int ERR_CONFIG = -3;
  public static final int ERR_IO = -4;
  public static final int ERR_ALREADY_STARTED = -5;
  public static final int ERR_NOT_STARTED = -6;
  public static final int ERR_CLOSED = -7;
  public static final int ERR_REJECTED = -8;
  public static final int ERR_NO_POSE = -9;
  public static final int ERR_BAD_ARG = -10;
  public static final int ERR_PANIC = -11;
  /** The native library could not be loaded: phil is off, the robot program runs on. */
  public static final int ERR_NO_LIBRARY = -13;

  private static final String[] NAMES = {
    "ERR_NO_LIBRARY", "ERR_ABI", "ERR_PANIC", "ERR_BAD_ARG", "ERR_NO_POSE", "ERR_REJECTED",
    "ERR_CLOSED", "ERR_NOT_STARTED", "ERR_ALREADY_STARTED", "ERR_IO", "ERR_CONFIG", "ERR_BAD_TEAM",
    "ERR_NULL", "OK", "QUEUE_FULL"
  };

  /** Why the native library is missing, or null when it loaded. */
  private static final String LOAD_ERROR = loadLibrary();

  /**
   * Loads libphilrio once (this runs once per class load, so the warning is printed once). A
   * missing library is not fatal: it must not take the robot program down with it.
   */
  private static String loadLibrary() {
    try {
      System.loadLibrary("philrio");
      return null;
    } catch (UnsatisfiedLinkError | SecurityException e) {
      String why =
          "phil: native library 'philrio' not loaded ("
              + e.getMessage()
              + "); phil is disabled: feeds return ERR_NO_LIBRARY and getPose() returns null."
              + " On a robot, deploy it with the vendordep (or deploy/rio.sh); in simulation,"
              + " this platform has no phil build.";
      System.err.println("WARNING: " + why);
      return why;
    }
  }

  /** True if the native library loaded; false: every call is a no-op (see the class notes). */
  public static boolean isAvailable() {
    return LOAD_ERROR == null;
  }

  private static final Cleaner CLEANER = Cleaner.create();

  /** The fused pose, WPILib-shaped. */
  public static final class Pose {
    /** Field position (m) and heading (rad, CCW positive). */
    public final double x, y, yaw;
    /** The instant the pose describes, FPGA clock (s): addVisionMeasurement's timestamp. */
    public final double timestampSeconds;
    /** Standard deviations of x, y (m) and yaw (rad). */
    public final double stdDevX, stdDevY, stdDevYaw;
    /** Field-frame velocity (m/s, rad/s). */
    public final double vx, vy, omega;
    /** How old the pose was when read (s). */
    public final double ageSeconds;
    public final long seq;
    /** Bit 0: a camera fix was applied; bit 1: just reset, not moved since. */
    public final int flags;

    Pose(double[] v) {
      x = v[0];
      y = v[1];
      yaw = v[2];
      timestampSeconds = v[3];
      stdDevX = v[4];
      stdDevY = v[5];
      stdDevYaw = v[6];
      vx = v[7];
      vy = v[8];
      omega = v[9];
      ageSeconds = v[10];
      seq = (long) v[11];
      flags = (int) v[12];
    }

    /** {x, y, yaw} standard deviations, for {@code VecBuilder.fill(...)}. */
    public double[] stdDevs() {
      return new double[] {stdDevX, stdDevY, stdDevYaw};
    }

    @Override
    public String toString() {
      return String.format(
          "Pose(x=%.3f m, y=%.3f m, yaw=%.4f rad, t=%.6f s, std=[%.4f, %.4f, %.4f])",
          x, y, yaw, timestampSeconds, stdDevX, stdDevY, stdDevYaw);
    }
  }

  /** Connection and clock health. */
  public static final class Status {
    public final boolean connected, clockSynced;
    public final long offsetMicros, offsetUncertaintyMicros, rttMicros;
    public final long posesReceived, posesLost, samplesDropped, samplesRejected, datagramsRejected;
    /** FPGA timestamps refused as wild (a stamp hours off the others). */
    public final long fpgaStampsRejected;
    /**
     * Fusion's counters from the newest health report (0 before one): inputs refused as
     * impossible, inputs stamped before ones already fused, camera fixes applied and not, new
     * wheel/gyro baselines (robot-code restart, encoder reset, gyro re-zero: not motion), and
     * estimates restored after becoming unusable.
     */
    public final long fusionInputsRejected, fusionInputsLate, fusionVisionAccepted,
        fusionVisionRejected, fusionRebaselines, fusionRecoveries;
    /** Fusion was restarted by the supervisor and resumed from its last pose. */
    public final boolean fusionResumed;

    Status(long[] v) {
      connected = v[0] != 0;
      clockSynced = v[1] != 0;
      offsetMicros = v[2];
      offsetUncertaintyMicros = v[3];
      rttMicros = v[4];
      posesReceived = v[5];
      posesLost = v[6];
      samplesDropped = v[7];
      samplesRejected = v[8];
      datagramsRejected = v[9];
      fpgaStampsRejected = v[10];
      fusionInputsRejected = v[11];
      fusionInputsLate = v[12];
      fusionVisionAccepted = v[13];
      fusionVisionRejected = v[14];
      fusionRebaselines = v[15];
      fusionRecoveries = v[16];
      fusionResumed = v[17] != 0;
    }
  }

  private final long handle;
  private final Cleaner.Cleanable cleanable;

  /**
   * A client that is not started yet: call {@link #start(int)} in robotInit. Without the native
   * library this is an inert client (see the class notes).
   */
  public Phil() {
    if (LOAD_ERROR != null) {
      handle = 0;
      cleanable = null;
      return;
    }
    long h = nativeNew();
    if (h == 0) {
      throw new OutOfMemoryError("phil: could not allocate the native client");
    }
    handle = h;
    cleanable = CLEANER.register(this, () -> nativeFree(h));
  }

  /** Starts talking to team {@code team}'s co-processor at 10.TE.AM.11:5808. */
  public void start(int team) {
    start(team, null);
  }

  /** Starts talking to the co-processor at {@code coprocAddress} ("HOST[:PORT]"). */
  public void start(int team, String coprocAddress) {
    start(team, coprocAddress, null);
  }

  /**
   * Like {@link #start(int, String)} ({@code coprocAddress} null: 10.TE.AM.11:5808), with the
   * co-processor's {@code team_key} passphrase: every datagram then carries a MAC.
   */
  public void start(int team, String coprocAddress, String teamKey) {
    if (LOAD_ERROR != null) {
      return;
    }
    int rc;
    try {
      rc = nativeStart(handle, team, coprocAddress, teamKey);
    } finally {
      Reference.reachabilityFence(this);
    }
    if (rc != OK) {
      throw new PhilException(rc, nativeLastError());
    }
  }

  private static final double NO = Double.NaN;

  /**
   * One loop's reads on a differential (tank) drive. NaN gyro yaw or rate: not provided.
   *
   * @param fpgaTimestampSeconds when the reads were taken, {@code Timer.getFPGATimestamp()}
   * @param gyroYawRad continuous gyro yaw, CCW positive
   * @param gyroRateRadPerSec yaw rate, CCW positive
   */
  public int feedDifferential(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double leftMeters,
      double rightMeters,
      double leftMetersPerSecond,
      double rightMetersPerSecond) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, NO, NO, NO, 1, leftMeters,
        rightMeters, leftMetersPerSecond, rightMetersPerSecond);
  }

  /**
   * {@link #feedDifferential(double, double, double, double, double, double, double)} with the
   * IMU's accelerometer too: specific force along robot x (forward), y (left), z (up) in m/s²,
   * gravity included (at rest z reads about +9.81), as SystemCore's {@code OnboardIMU}
   * getAccelX/Y/Z give it. NaN on any axis: no accelerometer reading.
   */
  public int feedDifferential(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double leftMeters,
      double rightMeters,
      double leftMetersPerSecond,
      double rightMetersPerSecond,
      double accelX,
      double accelY,
      double accelZ) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, accelX, accelY, accelZ, 1,
        leftMeters, rightMeters, leftMetersPerSecond, rightMetersPerSecond);
  }

  /** One loop's reads as robot-relative chassis speeds (WPILib ChassisSpeeds). */
  public int feedChassisSpeeds(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double vxMetersPerSecond,
      double vyMetersPerSecond,
      double omegaRadPerSecond) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, NO, NO, NO, 3, vxMetersPerSecond,
        vyMetersPerSecond, omegaRadPerSecond, 0.0);
  }

  /** Chassis speeds with the accelerometer too (as in the accelerometer feedDifferential). */
  public int feedChassisSpeeds(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double vxMetersPerSecond,
      double vyMetersPerSecond,
      double omegaRadPerSecond,
      double accelX,
      double accelY,
      double accelZ) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, accelX, accelY, accelZ, 3,
        vxMetersPerSecond, vyMetersPerSecond, omegaRadPerSecond, 0.0);
  }

  /**
   * One loop's reads on swerve / mecanum: {@code modules} holds distance (m), angle (rad) and
   * speed (m/s) for each of 1 to 4 modules, in the order of the co-processor's config.
   */
  public int feedModules(
      double fpgaTimestampSeconds, double gyroYawRad, double gyroRateRadPerSec, double[] modules) {
    return feedModules(fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, modules, NO, NO, NO);
  }

  /** Swerve / mecanum with the accelerometer too (as in the accelerometer feedDifferential). */
  public int feedModules(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double[] modules,
      double accelX,
      double accelY,
      double accelZ) {
    if (LOAD_ERROR != null) {
      return ERR_NO_LIBRARY;
    }
    try {
      return nativeFeedModules(
          handle, fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, accelX, accelY, accelZ,
          modules);
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** Only the gyro, e.g. while the drive motors are idle. */
  public int feedGyro(double fpgaTimestampSeconds, double gyroYawRad, double gyroRateRadPerSec) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, NO, NO, NO, 0, 0.0, 0.0, 0.0, 0.0);
  }

  /** Only the IMU: gyro and accelerometer (as in the accelerometer feedDifferential). */
  public int feedImu(
      double fpgaTimestampSeconds,
      double gyroYawRad,
      double gyroRateRadPerSec,
      double accelX,
      double accelY,
      double accelZ) {
    return feed(
        fpgaTimestampSeconds, gyroYawRad, gyroRateRadPerSec, accelX, accelY, accelZ, 0, 0.0, 0.0,
        0.0, 0.0);
  }

  private int feed(
      double fpgaS,
      double yawRad,
      double rateRadS,
      double ax,
      double ay,
      double az,
      int kind,
      double a,
      double b,
      double c,
      double d) {
    if (LOAD_ERROR != null) {
      return ERR_NO_LIBRARY;
    }
    try {
      return nativeFeed(handle, fpgaS, yawRad, rateRadS, ax, ay, az, kind, a, b, c, d);
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /**
   * Asks the co-processor to start recording (its {@code [record]} must be enabled) into a new
   * .wpilog named after {@code label}, e.g. in {@code autonomousInit}. Never blocks.
   */
  public int startRecording(String label) {
    if (LOAD_ERROR != null) {
      return ERR_NO_LIBRARY;
    }
    try {
      return nativeRecord(handle, label == null ? "" : label);
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** Asks the co-processor to stop recording. */
  public int stopRecording() {
    if (LOAD_ERROR != null) {
      return ERR_NO_LIBRARY;
    }
    try {
      return nativeRecord(handle, null);
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** "The robot is here now" (WPILib resetPosition), at an FPGA time. */
  public int resetPose(double fpgaTimestampSeconds, double x, double y, double yaw) {
    if (LOAD_ERROR != null) {
      return ERR_NO_LIBRARY;
    }
    try {

      return nativeSetPose(handle, fpgaTimestampSeconds, x, y, yaw);

    } finally {

      Reference.reachabilityFence(this);

    }
  }

  /** The newest fused pose, or null (none yet, not started, closed: see {@link #lastError()}). */
  public Pose getPose() {
    if (LOAD_ERROR != null) {
      return null;
    }
    double[] v = new double[13];
    try {
      return nativeLatestPose(handle, v) == OK ? new Pose(v) : null;
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** Connection and clock health, or null if not started or closed. */
  public Status getStatus() {
    if (LOAD_ERROR != null) {
      return null;
    }
    long[] v = new long[18];
    try {
      return nativeStatus(handle, v) == OK ? new Status(v) : null;
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** Stops the client (idempotent). The native memory is freed once this object is collected. */
  @Override
  public void close() {
    if (LOAD_ERROR != null) {
      return;
    }
    try {
      nativeClose(handle);
    } finally {
      Reference.reachabilityFence(this);
    }
  }

  /** Why the last call on this thread failed. */
  public static String lastError() {
    if (LOAD_ERROR != null) {
      return LOAD_ERROR;
    }
    String s = nativeLastError();
    return s == null ? "" : s;
  }

  /** The name of a result code, e.g. "ERR_CLOSED". */
  public static String errorName(int code) {
    int i = code + 13;
    return i >= 0 && i < NAMES.length ? NAMES[i] : "ERR_UNKNOWN(" + code + ")";
  }

  /** The library's robot clock, CLOCK_MONOTONIC in µs (for tests and diagnostics). */
  public static long nowMicros() {
    if (LOAD_ERROR != null) {
      return System.nanoTime() / 1000; // CLOCK_MONOTONIC on Linux, as the library's
    }
    return nativeNowUs();
  }

  private static native long nativeNew();

  private static native void nativeFree(long handle);

  private static native long nativeNowUs();

  private static native int nativeStart(long handle, int team, String coproc, String teamKey);

  private static native int nativeClose(long handle);

  private static native int nativeFeed(
      long handle,
      double fpgaS,
      double yawRad,
      double yawRateRadS,
      double ax,
      double ay,
      double az,
      int kind,
      double a,
      double b,
      double c,
      double d);

  private static native int nativeFeedModules(
      long handle,
      double fpgaS,
      double yawRad,
      double yawRateRadS,
      double ax,
      double ay,
      double az,
      double[] modules);

  private static native int nativeSetPose(long handle, double fpgaS, double x, double y, double yaw);

  private static native int nativeRecord(long handle, String label);

  private static native int nativeLatestPose(long handle, double[] out);

  private static native int nativeStatus(long handle, long[] out);

  private static native String nativeLastError();
}
