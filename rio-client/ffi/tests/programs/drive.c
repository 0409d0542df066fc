/* Drives a robot straight through the C ABI and prints the fused pose read back.
 *
 *   drive COPROC_ADDR [robot|fpga]
 *
 * The same script as every binding's test program (and the Rust reference in
 * tests/tests/bindings.rs): wait for the first pose while standing still, set the pose to
 * (1, 2, 0), then 101 differential samples 10 ms apart at 1 m/s from wheel distance 0 to 1 m,
 * gyro yaw 0, with explicit timestamps; wait for the pose of the last sample and print
 *   POSE x=.. y=.. yaw=.. std_x=.. std_y=.. std_yaw=.. cov0=.. .. cov8=.. t_robot_us=.. t_last_us=..
 * (and t_fpga=.. expected_t_fpga=.. in fpga mode); every binding's program prints such a line.
 * "fpga" stamps everything on a stand-in FPGA clock 1234.5 s behind the robot clock. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "phil_rio.h"

#define FPGA_BEHIND_US 1234500000ull

static void sleep_until_us(uint64_t t) {
    for (;;) {
        uint64_t now = phil_now_us();
        if (now >= t) return;
        struct timespec ts = {(time_t)((t - now) / 1000000u), (long)((t - now) % 1000000u) * 1000};
        nanosleep(&ts, NULL);
    }
}

static double fake_fpga_s(uint64_t robot_us) { return (double)(robot_us - FPGA_BEHIND_US) / 1e6; }

static int die(const char *what, int32_t code) {
    char msg[512];
    phil_last_error(msg, sizeof msg);
    fprintf(stderr, "%s: %s (%d): %s\n", what, phil_error_name(code), code, msg);
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: drive COPROC_ADDR [robot|fpga]\n");
        return 2;
    }
    int fpga = argc > 2 && strcmp(argv[2], "fpga") == 0;
    int32_t rc = PHIL_ABI_CHECK();
    if (rc != PHIL_OK) return die("abi", rc);

    phil_client *c = phil_client_new();
    phil_config cfg;
    phil_config_init(&cfg, 9999);
    cfg.coproc_addr = argv[1];
    rc = phil_start(c, &cfg);
    if (rc != PHIL_OK) return die("start", rc);

    phil_imu imu;
    memset(&imu, 0, sizeof imu);
    imu.valid = PHIL_IMU_YAW | PHIL_IMU_RATE;
    phil_drive drive;
    memset(&drive, 0, sizeof drive);
    drive.kind = PHIL_DRIVE_DIFFERENTIAL;

    phil_pose pose;
    uint64_t deadline = phil_now_us() + 15000000u;
    while (phil_latest_pose(c, &pose) != PHIL_OK) {
        if (phil_now_us() > deadline) return die("no pose within 15 s", PHIL_ERR_NO_POSE);
        uint64_t now = phil_now_us();
        rc = fpga ? phil_feed_fpga(c, fake_fpga_s(now), &imu, &drive) : phil_feed(c, now, &imu, &drive);
        if (rc < 0) return die("feed", rc);
        sleep_until_us(now + 10000);
    }

    uint64_t now = phil_now_us();
    rc = fpga ? phil_set_pose_fpga(c, fake_fpga_s(now), 1.0, 2.0, 0.0) : phil_set_pose(c, now, 1.0, 2.0, 0.0);
    if (rc != PHIL_OK) return die("set_pose", rc);
    rc = phil_start_recording(c, "bindings");
    if (rc != PHIL_OK) return die("start_recording", rc);
    uint64_t t0 = phil_now_us() + 1000;
    uint64_t t_last = 0;
    for (int i = 0; i <= 100; i++) {
        uint64_t t = t0 + (uint64_t)i * 10000u;
        sleep_until_us(t);
        drive.left_m = drive.right_m = i * 0.01;
        drive.left_mps = drive.right_mps = 1.0;
        rc = fpga ? phil_feed_fpga(c, fake_fpga_s(t), &imu, &drive) : phil_feed(c, t, &imu, &drive);
        if (rc != PHIL_OK) return die("feed", rc);
        t_last = t;
    }
    deadline = phil_now_us() + 3000000u;
    for (;;) {
        rc = phil_latest_pose(c, &pose);
        if (rc == PHIL_OK && llabs((long long)pose.t_robot_us - (long long)t_last) <= 2000) break;
        if (phil_now_us() > deadline) return die("pose of the last sample never came", rc);
        sleep_until_us(phil_now_us() + 2000);
    }
    printf("POSE x=%.17g y=%.17g yaw=%.17g std_x=%.17g std_y=%.17g std_yaw=%.17g", pose.x_m, pose.y_m,
           pose.yaw_rad, pose.std_x_m, pose.std_y_m, pose.std_yaw_rad);
    for (int k = 0; k < 9; k++) printf(" cov%d=%.17g", k, pose.covariance[k]);
    printf(" t_robot_us=%llu t_last_us=%llu", (unsigned long long)pose.t_robot_us, (unsigned long long)t_last);
    if (fpga) printf(" t_fpga=%.17g expected_t_fpga=%.17g", pose.timestamp_fpga_s, fake_fpga_s(t_last));
    printf("\n");
    rc = phil_stop_recording(c);
    if (rc != PHIL_OK) return die("stop_recording", rc);
    rc = phil_close(c);
    if (rc != PHIL_OK) return die("close", rc);
    phil_client_free(c);
    return 0;
}
