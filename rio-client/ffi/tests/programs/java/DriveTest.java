import org.philfrc.phil.Phil;

/**
 * The drive script of drive.c through the Java binding, on a stand-in FPGA clock 1234.5 s behind
 * the robot clock (as Timer.getFPGATimestamp() would be). Prints the same POSE line.
 *
 * <p>java -Djava.library.path=target/release -cp CLASSES DriveTest COPROC_ADDR
 */
public final class DriveTest {
  static double fakeFpga(long robotUs) {
    return (robotUs - 1_234_500_000L) / 1e6;
  }

  static void sleepUntil(long tUs) throws InterruptedException {
    for (long now = Phil.nowMicros(); now < tUs; now = Phil.nowMicros()) {
      long d = tUs - now;
      Thread.sleep(d / 1000, (int) (d % 1000) * 1000);
    }
  }

  public static void main(String[] args) throws Exception {
    try (Phil phil = new Phil()) {
      phil.start(9999, args[0]);
      long deadline = Phil.nowMicros() + 15_000_000L;
      while (phil.getPose() == null) {
        if (Phil.nowMicros() > deadline) {
          throw new IllegalStateException("no pose within 15 s: " + Phil.lastError());
        }
        long now = Phil.nowMicros();
        phil.feedDifferential(fakeFpga(now), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        sleepUntil(now + 10_000);
      }
      int rc = phil.resetPose(fakeFpga(Phil.nowMicros()), 1.0, 2.0, 0.0);
      if (rc != Phil.OK) {
        throw new IllegalStateException("resetPose: " + Phil.errorName(rc));
      }
      rc = phil.startRecording("bindings");
      if (rc != Phil.OK) {
        throw new IllegalStateException("startRecording: " + Phil.errorName(rc));
      }
      long t0 = Phil.nowMicros() + 1000;
      double lastFpga = 0;
      for (int i = 0; i <= 100; i++) {
        long t = t0 + i * 10_000L;
        sleepUntil(t);
        double d = i * 0.01;
        rc = phil.feedDifferential(fakeFpga(t), 0.0, 0.0, d, d, 1.0, 1.0);
        if (rc != Phil.OK) {
          throw new IllegalStateException("feed: " + Phil.errorName(rc) + " " + Phil.lastError());
        }
        lastFpga = fakeFpga(t);
      }
      deadline = Phil.nowMicros() + 3_000_000L;
      Phil.Pose p;
      while (true) {
        p = phil.getPose();
        if (p != null && Math.abs(p.timestampSeconds - lastFpga) <= 0.002) {
          break;
        }
        if (Phil.nowMicros() > deadline) {
          throw new IllegalStateException("pose of the last sample never came: " + p);
        }
        sleepUntil(Phil.nowMicros() + 2000);
      }
      System.out.printf(
          "POSE x=%s y=%s yaw=%s std_x=%s std_y=%s std_yaw=%s t_fpga=%s expected_t_fpga=%s%n",
          Double.toString(p.x), Double.toString(p.y), Double.toString(p.yaw),
          Double.toString(p.stdDevX), Double.toString(p.stdDevY), Double.toString(p.stdDevYaw),
          Double.toString(p.timestampSeconds), Double.toString(lastFpga));
      rc = phil.stopRecording();
      if (rc != Phil.OK) {
        throw new IllegalStateException("stopRecording: " + Phil.errorName(rc));
      }
    }
  }
}
