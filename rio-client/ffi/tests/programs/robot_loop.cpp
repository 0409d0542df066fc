// A robot program's loop through phil_rio.hpp built with PHIL_RIO_RUNTIME_LOAD (no -lphilrio):
// start, then every loop one feed with gyro yaw, yaw rate and accelerometer, as a SystemCore
// robot feeding its onboard IMU would, and a pose read. With the library (PHIL_RIO_LIB or the
// loader's path) it feeds ADDR; without it every loop must run all the same.
//
//   robot_loop ADDR LOOPS
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>

#include "phil_rio.hpp"

namespace {
int failed = 0;
void Expect(const char *what, bool ok) {
    if (!ok) {
        failed++;
        std::printf("FAIL %s\n", what);
    }
}
}  // namespace

int main(int argc, char **argv) {
    if (argc < 3) return 2;
    const char *addr = argv[1];
    const int loops = std::atoi(argv[2]);
    phil::Client phil;
    const int32_t started = phil.Start(1234, addr);
    phil::Client second;  // a second client warns no more than the first
    const bool available = phil::Client::Available();
    if (!available) {
        Expect("start", started == PHIL_ERR_NO_LIBRARY);
        Expect("chassis speeds", phil.FeedChassisSpeeds(1, 0, 0, 0, 0, 0) == PHIL_ERR_NO_LIBRARY);
        Expect("feed", phil.Feed(1, nullptr, nullptr) == PHIL_ERR_NO_LIBRARY);
        Expect("set pose", phil.SetPose(1, 0, 0, 0) == PHIL_ERR_NO_LIBRARY);
        Expect("status", !phil.GetStatus() && !second.GetStatus());
        Expect("abi", phil::Client::CheckAbi() == PHIL_ERR_NO_LIBRARY);
        Expect("name", std::strcmp(phil::Client::ErrorName(PHIL_ERR_NO_LIBRARY),
                                   "PHIL_ERR_NO_LIBRARY") == 0);
        Expect("last error", phil::Client::LastError().find("not loaded") != std::string::npos);
        Expect("clock", phil::Client::NowUs() > 0);
    } else {
        Expect("start", started == PHIL_OK);
        Expect("abi", phil::Client::CheckAbi() == PHIL_OK);
    }
    int fed = 0, no_library = 0, poses = 0;
    for (int i = 0; i < loops; i++) {
        const double fpga = static_cast<double>(phil::Client::NowUs()) / 1e6 - 1.0;
        const double d = 0.01 * i;
        const int32_t rc = phil.FeedDifferential(fpga, 0.001 * i, 0.05, d, d, 0.5, 0.5,
                                                 {0.25, -0.5, 9.75});
        if (rc == PHIL_OK || rc == PHIL_QUEUE_FULL) {
            fed++;
        } else if (rc == PHIL_ERR_NO_LIBRARY) {
            no_library++;
        } else {
            Expect(phil::Client::ErrorName(rc), false);
        }
        if (phil.LatestPose()) poses++;
        std::printf("loop %d\n", i);
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    phil.Close();
    std::printf("DONE loops=%d fed=%d no_library=%d poses=%d available=%s failed=%d\n", loops, fed,
                no_library, poses, available ? "true" : "false", failed);
    return 0;
}
