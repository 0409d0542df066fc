"""A robot program's loop through the Python binding, as a SystemCore robot feeding its onboard
IMU would run it: start, then every loop one feed with gyro yaw, yaw rate and accelerometer, and
a pose read. With the library it feeds ADDR; without it (PHIL_RIO_LIB naming no file, nothing
next to phil_rio.py) every loop must run all the same.

    python3 robot_loop.py ADDR LOOPS
"""
import sys
import time

import phil_rio

addr, loops = sys.argv[1], int(sys.argv[2])
failed = 0


def expect(what, ok):
    global failed
    if not ok:
        failed += 1
        print("FAIL " + what)


phil = phil_rio.Phil()
phil.start(1234, addr)
second = phil_rio.Phil()  # a second client warns no more than the first
if not phil_rio.available():
    expect("chassis speeds", phil.feed_chassis_speeds(1, 0, 0, 0, 0, 0) == phil_rio.ERR_NO_LIBRARY)
    expect("modules", phil.feed_modules(1, 0, 0, [(0, 0, 0)]) == phil_rio.ERR_NO_LIBRARY)
    expect("imu", phil.feed_imu(1, 0, 0, (0, 0, 9.8)) == phil_rio.ERR_NO_LIBRARY)
    expect("reset", phil.reset_pose(1, 0, 0, 0) == phil_rio.ERR_NO_LIBRARY)
    expect("status", phil.status() is None and second.status() is None)
    expect("name", phil_rio.error_name(phil_rio.ERR_NO_LIBRARY) == "PHIL_ERR_NO_LIBRARY")
    expect("last_error", "not loaded" in phil_rio.last_error())
    expect("clock", phil_rio.now_us() > 0)
fed = no_library = poses = 0
for i in range(loops):
    fpga = phil_rio.now_us() / 1e6 - 1.0
    d = 0.01 * i
    rc = phil.feed_differential(fpga, 0.001 * i, 0.05, d, d, 0.5, 0.5, accel=(0.25, -0.5, 9.75))
    if rc in (phil_rio.OK, phil_rio.QUEUE_FULL):
        fed += 1
    elif rc == phil_rio.ERR_NO_LIBRARY:
        no_library += 1
    else:
        expect(f"feed {i}: {phil_rio.error_name(rc)} {phil_rio.last_error()}", False)
    if phil.get_pose() is not None:
        poses += 1
    print(f"loop {i}")
    time.sleep(0.002)
phil.close()
second.close()
print(f"DONE loops={loops} fed={fed} no_library={no_library} poses={poses} "
      f"available={str(phil_rio.available()).lower()} failed={failed}")
