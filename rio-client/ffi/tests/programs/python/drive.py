"""The drive script of drive.c through the Python binding (phil_rio.py), on a stand-in FPGA clock
1234.5 s behind the robot clock. Prints the same POSE line.

    PHIL_RIO_LIB=target/release/libphilrio.so PYTHONPATH=rio-client/python python3 drive.py ADDR
"""
import sys
import time

import phil_rio

FPGA_BEHIND_US = 1_234_500_000


def fake_fpga(robot_us):
    return (robot_us - FPGA_BEHIND_US) / 1e6


def sleep_until(t_us):
    while True:
        now = phil_rio.now_us()
        if now >= t_us:
            return
        time.sleep((t_us - now) / 1e6)


def main():
    phil = phil_rio.Phil()
    phil.start(9999, sys.argv[1])
    deadline = phil_rio.now_us() + 15_000_000
    while phil.get_pose() is None:
        if phil_rio.now_us() > deadline:
            sys.exit("no pose within 15 s: " + phil_rio.last_error())
        now = phil_rio.now_us()
        phil.feed_differential(fake_fpga(now), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        sleep_until(now + 10_000)
    rc = phil.reset_pose(fake_fpga(phil_rio.now_us()), 1.0, 2.0, 0.0)
    assert rc == phil_rio.OK, phil_rio.error_name(rc)
    rc = phil.start_recording("bindings")
    assert rc == phil_rio.OK, phil_rio.error_name(rc)
    t0 = phil_rio.now_us() + 1000
    t_last = 0
    for i in range(101):
        t = t0 + i * 10_000
        sleep_until(t)
        d = i * 0.01
        rc = phil.feed_differential(fake_fpga(t), 0.0, 0.0, d, d, 1.0, 1.0)
        assert rc == phil_rio.OK, (phil_rio.error_name(rc), phil_rio.last_error())
        t_last = t
    deadline = phil_rio.now_us() + 3_000_000
    while True:
        p = phil.get_pose()
        if p is not None and abs(p.t_robot_us - t_last) <= 2000:
            break
        if phil_rio.now_us() > deadline:
            sys.exit(f"pose of the last sample never came: {p}")
        sleep_until(phil_rio.now_us() + 2000)
    fields = [f"x={p.x!r}", f"y={p.y!r}", f"yaw={p.yaw!r}"]
    fields += [f"std_{k}={v!r}" for k, v in zip(("x", "y", "yaw"), p.std_devs)]
    fields += [f"cov{k}={v!r}" for k, v in enumerate(p.covariance)]
    fields += [f"t_robot_us={p.t_robot_us}", f"t_last_us={t_last}"]
    fields += [f"t_fpga={p.timestamp_s!r}", f"expected_t_fpga={fake_fpga(t_last)!r}"]
    print("POSE " + " ".join(fields))
    assert phil.stop_recording() == phil_rio.OK
    assert phil.close() == phil_rio.OK


if __name__ == "__main__":
    main()
