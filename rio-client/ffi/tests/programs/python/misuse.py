"""Misuse of the Python binding: each case gives its error, nothing crashes."""
import sys
import time

import phil_rio

passed = failed = 0


def check(what, ok):
    global passed, failed
    if ok:
        passed += 1
    else:
        failed += 1
    print(("ok   " if ok else "FAIL ") + what)


def expect(what, got, want):
    check(f"{what} -> {phil_rio.error_name(got)} {phil_rio.last_error()!r}", got == want)


def expect_raises(what, f, code, text):
    try:
        f()
        check(what + " (did not raise)", False)
    except phil_rio.PhilError as e:
        check(f"{what} -> {e}", e.code == code and text in str(e))


addr = sys.argv[1]
phil = phil_rio.Phil()
expect("feed before start", phil.feed_differential(1.0, 0, 0, 0, 0, 0, 0), phil_rio.ERR_NOT_STARTED)
check("get_pose before start is None", phil.get_pose() is None)
expect_raises("start team 0", lambda: phil.start(0, addr), phil_rio.ERR_BAD_TEAM, "1..=25599")
expect_raises("start team 30000", lambda: phil.start(30000, addr), phil_rio.ERR_BAD_TEAM, "30000")
expect_raises("start team -1", lambda: phil.start(-1, addr), phil_rio.ERR_BAD_TEAM, "-1")
expect_raises("start bad address", lambda: phil.start(9999, "nowhere"), phil_rio.ERR_CONFIG, "nowhere")
phil.start(9999, addr)
expect_raises("double start", lambda: phil.start(9999, addr), phil_rio.ERR_ALREADY_STARTED, "already")
expect("feed NaN distance", phil.feed_differential(1.0, 0, 0, float("nan"), 0, 0, 0), phil_rio.ERR_REJECTED)
expect("feed inf FPGA time", phil.feed_differential(float("inf"), 0, 0, 0, 0, 0, 0), phil_rio.ERR_BAD_ARG)
expect("feed 5 modules", phil.feed_modules(1.0, 0, 0, [(0, 0, 0)] * 5), phil_rio.ERR_BAD_ARG)
expect("feed 4 modules", phil.feed_modules(1.0, 0, 0, [(0, 0, 0)] * 4), phil_rio.OK)
# A null handle straight through ctypes.
lib = phil_rio.lib()
expect("feed on a NULL handle", lib.phil_feed(None, 0, None, None), phil_rio.ERR_NULL)
expect("latest_pose on a NULL handle", lib.phil_latest_pose(None, None), phil_rio.ERR_NULL)
expect("close on a NULL handle", lib.phil_close(None), phil_rio.ERR_NULL)
check("status while running", phil.status() is not None)
expect("close", phil.close(), phil_rio.OK)
expect("close again", phil.close(), phil_rio.OK)
expect("feed after close", phil.feed_differential(1.0, 0, 0, 0, 0, 0, 0), phil_rio.ERR_CLOSED)
check("get_pose after close is None", phil.get_pose() is None)
expect_raises("start after close", lambda: phil.start(9999, addr), phil_rio.ERR_CLOSED, "closed")

other = phil_rio.Phil()
other.start(1234, addr)
for i in range(100):
    other.feed_differential(1.0 + i * 0.01, 0, 0, 0, 0, 0, 0)
    time.sleep(0.01)
s = other.status()
check("wrong team: no pose, not synced", other.get_pose() is None and not s["clock_synced"] and not s["connected"])
del other
print(f"python misuse: {passed} passed, {failed} failed")
sys.exit(0 if failed == 0 else 1)
