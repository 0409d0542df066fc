import org.philfrc.phil.Phil;
import org.philfrc.phil.PhilException;

/** Misuse of the Java binding: each case gives its error, nothing crashes. */
public final class MisuseTest {
  static int passed, failed;

  static void expect(String what, int got, int want) {
    check(what + " -> " + Phil.errorName(got) + " \"" + Phil.lastError() + "\"", got == want);
  }

  static void check(String what, boolean ok) {
    if (ok) {
      passed++;
    } else {
      failed++;
    }
    System.out.println((ok ? "ok   " : "FAIL ") + what);
  }

  static void expectThrows(String what, Runnable r, int code, String inMessage) {
    try {
      r.run();
      check(what + " (did not throw)", false);
    } catch (PhilException e) {
      check(what + " -> " + e.getMessage(), e.code() == code && e.getMessage().contains(inMessage));
    }
  }

  public static void main(String[] args) throws Exception {
    String addr = args[0];
    Phil phil = new Phil();
    expect("feed before start", phil.feedDifferential(1.0, 0, 0, 0, 0, 0, 0), Phil.ERR_NOT_STARTED);
    check("getPose before start is null", phil.getPose() == null);
    expectThrows("start team 0", () -> phil.start(0, addr), Phil.ERR_BAD_TEAM, "1..=25599");
    expectThrows("start team 25600", () -> phil.start(25600, addr), Phil.ERR_BAD_TEAM, "25600");
    expectThrows("start team -5", () -> phil.start(-5, addr), Phil.ERR_BAD_TEAM, "-5 is not valid");
    expectThrows("start bad address", () -> phil.start(9999, "not an address"), Phil.ERR_CONFIG,
        "address");
    phil.start(9999, addr);
    check("start", true);
    expectThrows("double start", () -> phil.start(9999, addr), Phil.ERR_ALREADY_STARTED,
        "already running");
    expect("feed NaN distance",
        phil.feedDifferential(1.0, 0, 0, Double.NaN, 0, 0, 0), Phil.ERR_REJECTED);
    expect("feed NaN FPGA time",
        phil.feedDifferential(Double.NaN, 0, 0, 0, 0, 0, 0), Phil.ERR_BAD_ARG);
    expect("feed 5 modules", phil.feedModules(1.0, 0, 0, new double[15]), Phil.ERR_BAD_ARG);
    expect("feed modules null", phil.feedModules(1.0, 0, 0, null), Phil.ERR_NULL);
    expect("feed modules 2 numbers", phil.feedModules(1.0, 0, 0, new double[2]), Phil.ERR_BAD_ARG);
    expect("feed 2 modules", phil.feedModules(1.0, 0, 0, new double[6]), Phil.OK);
    expect("feed gyro only", phil.feedGyro(1.0, 0.0, Double.NaN), Phil.OK);
    expect("feed nothing (gyro NaN, NaN)", phil.feedGyro(1.0, Double.NaN, Double.NaN),
        Phil.ERR_REJECTED);
    check("status while running", phil.getStatus() != null);
    phil.close();
    phil.close();
    check("close twice", true);
    expect("feed after close", phil.feedDifferential(1.0, 0, 0, 0, 0, 0, 0), Phil.ERR_CLOSED);
    expect("resetPose after close", phil.resetPose(1.0, 0, 0, 0), Phil.ERR_CLOSED);
    check("getPose after close is null", phil.getPose() == null);
    check("getStatus after close is null", phil.getStatus() == null);
    expectThrows("start after close", () -> phil.start(9999, addr), Phil.ERR_CLOSED, "closed");

    // Wrong team for the running service: starts, but never synced and no pose.
    try (Phil other = new Phil()) {
      other.start(1234, addr);
      for (int i = 0; i < 100; i++) {
        other.feedDifferential(1.0 + i * 0.01, 0, 0, 0, 0, 0, 0);
        Thread.sleep(10);
      }
      Phil.Status s = other.getStatus();
      check("wrong team: no pose, not synced", other.getPose() == null && !s.clockSynced
          && !s.connected);
    }
    // Many handles dropped without close: the Cleaner frees them, nothing crashes.
    for (int i = 0; i < 1000; i++) {
      new Phil();
    }
    System.gc();
    Thread.sleep(100);
    check("1000 unclosed, unreachable clients collected", true);
    System.out.println("java misuse: " + passed + " passed, " + failed + " failed");
    System.exit(failed == 0 ? 0 : 1);
  }
}
