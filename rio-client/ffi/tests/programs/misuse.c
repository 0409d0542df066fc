/* Misuse of the C ABI: every case must return the documented error and nothing may crash.
 *
 *   misuse COPROC_ADDR      (a running service that accepts team 9999 only)
 *
 * Prints one line per check ("ok ..." / "FAIL ...") and "misuse: N passed, M failed". */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "phil_rio.h"

static int passed, failed;

static void expect(const char *what, int32_t got, int32_t want) {
    char msg[256];
    phil_last_error(msg, sizeof msg);
    if (got == want) {
        passed++;
        printf("ok   %-40s %s  \"%s\"\n", what, phil_error_name(got), want < 0 ? msg : "");
    } else {
        failed++;
        printf("FAIL %-40s got %s (%d), want %s: %s\n", what, phil_error_name(got), got, phil_error_name(want), msg);
    }
}

static void check(const char *what, int cond) {
    if (cond) passed++; else failed++;
    printf("%s %s\n", cond ? "ok  " : "FAIL", what);
}

static void sleep_ms(int ms) {
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

static volatile int feeder_stop;
static int feeder_closed_seen, feeder_bad;

static void *feeder(void *arg) {
    phil_client *c = arg;
    phil_drive d;
    memset(&d, 0, sizeof d);
    d.kind = PHIL_DRIVE_DIFFERENTIAL;
    while (!feeder_stop) {
        int32_t rc = phil_feed(c, 0, NULL, &d);
        if (rc == PHIL_ERR_CLOSED) feeder_closed_seen = 1;
        else if (rc != PHIL_OK && rc != PHIL_QUEUE_FULL) feeder_bad = 1;
    }
    return NULL;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: misuse COPROC_ADDR\n");
        return 2;
    }
    const char *addr = argv[1];
    phil_config cfg;
    phil_config_init(&cfg, 9999);
    cfg.coproc_addr = addr;
    phil_drive drive;
    memset(&drive, 0, sizeof drive);
    drive.kind = PHIL_DRIVE_DIFFERENTIAL;
    phil_imu imu;
    memset(&imu, 0, sizeof imu);
    imu.valid = PHIL_IMU_YAW;
    phil_pose pose;
    phil_client_status st;
    phil_vision fix;
    memset(&fix, 0, sizeof fix);

    /* Null handle. */
    expect("start(NULL)", phil_start(NULL, &cfg), PHIL_ERR_NULL);
    expect("feed(NULL)", phil_feed(NULL, 0, &imu, &drive), PHIL_ERR_NULL);
    expect("feed_fpga(NULL)", phil_feed_fpga(NULL, 1.0, &imu, &drive), PHIL_ERR_NULL);
    expect("observe_fpga_time(NULL)", phil_observe_fpga_time(NULL, 1.0), PHIL_ERR_NULL);
    expect("set_pose(NULL)", phil_set_pose(NULL, 0, 1, 2, 3), PHIL_ERR_NULL);
    expect("set_pose_fpga(NULL)", phil_set_pose_fpga(NULL, 1.0, 1, 2, 3), PHIL_ERR_NULL);
    expect("feed_vision(NULL)", phil_feed_vision(NULL, &fix), PHIL_ERR_NULL);
    expect("latest_pose(NULL)", phil_latest_pose(NULL, &pose), PHIL_ERR_NULL);
    expect("status(NULL)", phil_status(NULL, &st), PHIL_ERR_NULL);
    expect("close(NULL)", phil_close(NULL), PHIL_ERR_NULL);
    expect("config_init(NULL)", phil_config_init(NULL, 1), PHIL_ERR_NULL);
    phil_client_free(NULL);
    check("client_free(NULL) returns", 1);

    phil_client *c = phil_client_new();
    check("client_new", c != NULL);

    /* Before start. */
    expect("feed before start", phil_feed(c, 0, &imu, &drive), PHIL_ERR_NOT_STARTED);
    expect("latest_pose before start", phil_latest_pose(c, &pose), PHIL_ERR_NOT_STARTED);

    /* Bad team numbers and configs: refused, and the handle can still start afterwards. */
    phil_config bad = cfg;
    bad.team = 0;
    expect("start team 0", phil_start(c, &bad), PHIL_ERR_BAD_TEAM);
    char msg[256];
    phil_last_error(msg, sizeof msg);
    check("team error names the valid range", strstr(msg, "1..=25599") != NULL && strstr(msg, "0") != NULL);
    bad.team = 25600;
    expect("start team 25600", phil_start(c, &bad), PHIL_ERR_BAD_TEAM);
    bad.team = 0xFFFFFFFFu;
    expect("start team 4294967295", phil_start(c, &bad), PHIL_ERR_BAD_TEAM);
    bad = cfg;
    bad.coproc_addr = "roborio-1234-frc.local";
    expect("start bad coproc address", phil_start(c, &bad), PHIL_ERR_CONFIG);
    bad = cfg;
    bad.queue_capacity = 1u << 20;
    expect("start queue too large", phil_start(c, &bad), PHIL_ERR_CONFIG);
    expect("start NULL cfg", phil_start(c, NULL), PHIL_ERR_NULL);

    /* Start, then start again. */
    expect("start", phil_start(c, &cfg), PHIL_OK);
    expect("double start", phil_start(c, &cfg), PHIL_ERR_ALREADY_STARTED);

    /* Bad readings. */
    phil_drive nan_drive = drive;
    nan_drive.left_m = NAN;
    expect("feed NaN wheel distance", phil_feed(c, 0, NULL, &nan_drive), PHIL_ERR_REJECTED);
    expect("feed nothing", phil_feed(c, 0, NULL, NULL), PHIL_ERR_REJECTED);
    phil_drive odd = drive;
    odd.kind = 7;
    expect("feed unknown drive kind", phil_feed(c, 0, NULL, &odd), PHIL_ERR_BAD_ARG);
    odd.kind = PHIL_DRIVE_MODULES;
    odd.module_count = 5;
    expect("feed 5 swerve modules", phil_feed(c, 0, NULL, &odd), PHIL_ERR_BAD_ARG);
    phil_imu odd_imu = imu;
    odd_imu.valid = 0x100;
    expect("feed unknown IMU valid bits", phil_feed(c, 0, &odd_imu, NULL), PHIL_ERR_BAD_ARG);
    expect("feed_fpga NaN time", phil_feed_fpga(c, NAN, &imu, &drive), PHIL_ERR_BAD_ARG);
    expect("feed_fpga negative time", phil_feed_fpga(c, -1.0, &imu, &drive), PHIL_ERR_BAD_ARG);
    expect("set_pose infinite x", phil_set_pose(c, 0, INFINITY, 0, 0), PHIL_ERR_REJECTED);
    fix.camera_id = 300;
    expect("feed_vision camera 300", phil_feed_vision(c, &fix), PHIL_ERR_BAD_ARG);
    expect("feed_vision NULL fix", phil_feed_vision(c, NULL), PHIL_ERR_NULL);
    expect("latest_pose NULL out", phil_latest_pose(c, NULL), PHIL_ERR_NULL);
    expect("status NULL out", phil_status(c, NULL), PHIL_ERR_NULL);
    expect("good feed still works", phil_feed(c, 0, &imu, &drive), PHIL_OK);
    expect("status", phil_status(c, &st), PHIL_OK);
    check("rejected samples are counted (NaN drive, infinite pose)", st.samples_rejected >= 2);

    /* Wrong team for this service: no error at start (UDP cannot know), but never synced and
     * no pose, which status and latest_pose report. */
    phil_client *other = phil_client_new();
    phil_config wrong = cfg;
    wrong.team = 1234;
    expect("start team 1234 against team 9999's service", phil_start(other, &wrong), PHIL_OK);
    for (int i = 0; i < 100; i++) {
        phil_feed(other, 0, &imu, &drive);
        sleep_ms(10);
    }
    expect("wrong team: latest_pose", phil_latest_pose(other, &pose), PHIL_ERR_NO_POSE);
    expect("wrong team: status", phil_status(other, &st), PHIL_OK);
    check("wrong team: never synced, not connected", !st.clock_synced && !st.connected);
    phil_client_free(other);

    /* Close while another thread feeds; then feed after close. */
    pthread_t th;
    pthread_create(&th, NULL, feeder, c);
    sleep_ms(50);
    expect("close while another thread feeds", phil_close(c), PHIL_OK);
    sleep_ms(20);
    feeder_stop = 1;
    pthread_join(th, NULL);
    check("feeder thread saw PHIL_ERR_CLOSED and nothing else", feeder_closed_seen && !feeder_bad);
    expect("close again", phil_close(c), PHIL_OK);
    expect("feed after close", phil_feed(c, 0, &imu, &drive), PHIL_ERR_CLOSED);
    expect("feed_fpga after close", phil_feed_fpga(c, 1.0, &imu, &drive), PHIL_ERR_CLOSED);
    expect("set_pose after close", phil_set_pose(c, 0, 0, 0, 0), PHIL_ERR_CLOSED);
    expect("latest_pose after close", phil_latest_pose(c, &pose), PHIL_ERR_CLOSED);
    expect("status after close", phil_status(c, &st), PHIL_ERR_CLOSED);
    expect("start after close", phil_start(c, &cfg), PHIL_ERR_CLOSED);
    phil_client_free(c);

    /* ABI and messages. */
    expect("abi check, this header", PHIL_ABI_CHECK(), PHIL_OK);
    expect("abi check, wrong pose size",
           phil_abi_check(PHIL_ABI_VERSION, sizeof(phil_config), sizeof(phil_imu), sizeof(phil_drive),
                          sizeof(phil_pose) - 8, sizeof(phil_client_status), sizeof(phil_vision)),
           PHIL_ERR_ABI);
    size_t full = phil_last_error(NULL, 0);
    char small[8];
    size_t n = phil_last_error(small, sizeof small);
    check("last_error truncates with a NUL and reports the full length", n == full && full > 7 && strlen(small) == 7);
    check("error_name of an unknown code", strcmp(phil_error_name(-999), "PHIL_ERR_UNKNOWN") == 0);
    check("abi version", phil_abi_version() == PHIL_ABI_VERSION);

    printf("misuse: %d passed, %d failed\n", passed, failed);
    return failed == 0 ? 0 : 1;
}
