import org.philfrc.phil.Phil;

/**
 * A robot program's loop through the Java binding, as a SystemCore robot feeding its onboard
 * IMU would run it: start in robotInit, then every loop one feed with gyro yaw, yaw rate and
 * accelerometer, and a pose read. With the library it feeds ADDR; without it (no libphilrio on
 * java.library.path, e.g. a desktop simulation) every loop must run all the same.
 *
 * <pre>java RobotLoop ADDR LOOPS</pre>
 */
public final class RobotLoop {
  static int failed;

  static void expect(String what, boolean ok) {
    if (!ok) {
      failed++;
      System.out.println("FAIL " + what);
    }
  }

  public static void main(String[] args) throws InterruptedException {
    String addr = args[0];
    int loops = Integer.parseInt(args[1]);
    Phil phil = new Phil(); // a field of the Robot class
    phil.start(1234, addr); // robotInit
    Phil second = new Phil(); // a second client warns no more than the first
    if (!Phil.isAvailable()) {
      expect("chassis speeds", phil.feedChassisSpeeds(1, 0, 0, 0, 0, 0) == Phil.ERR_NO_LIBRARY);
      expect("modules", phil.feedModules(1, 0, 0, new double[3]) == Phil.ERR_NO_LIBRARY);
      expect("gyro", phil.feedGyro(1, 0, 0) == Phil.ERR_NO_LIBRARY);
      expect("imu", phil.feedImu(1, 0, 0, 0, 0, 9.8) == Phil.ERR_NO_LIBRARY);
      expect("reset", phil.resetPose(1, 0, 0, 0) == Phil.ERR_NO_LIBRARY);
      expect("status", phil.getStatus() == null && second.getStatus() == null);
      expect("name", Phil.errorName(Phil.ERR_NO_LIBRARY).equals("ERR_NO_LIBRARY"));
      expect("lastError", Phil.lastError().contains("not loaded"));
      expect("clock", Phil.nowMicros() > 0);
    }
    int fed = 0;
    int noLibrary = 0;
    int poses = 0;
    for (int i = 0; i < loops; i++) { // robotPeriodic
      double fpga = Phil.nowMicros() / 1e6 - 1.0;
      double d = 0.01 * i;
      int rc = phil.feedDifferential(fpga, 0.001 * i, 0.05, d, d, 0.5, 0.5, 0.25, -0.5, 9.75);
      if (rc == Phil.OK || rc == Phil.QUEUE_FULL) {
        fed++;
      } else if (rc == Phil.ERR_NO_LIBRARY) {
        noLibrary++;
      } else {
        expect("feed " + i + ": " + Phil.errorName(rc) + " " + Phil.lastError(), false);
      }
      if (phil.getPose() != null) {
        poses++;
      }
      System.out.println("loop " + i);
      Thread.sleep(2);
    }
    phil.close();
    second.close();
    System.out.println(
        "DONE loops="
            + loops
            + " fed="
            + fed
            + " no_library="
            + noLibrary
            + " poses="
            + poses
            + " available="
            + Phil.isAvailable()
            + " failed="
            + failed);
  }
}
