// The drive script of drive.c, through the C++ wrapper (phil_rio.hpp) and the FPGA-clock calls,
// as WPILib C++ robot code would use them. Prints the same POSE line.
#include <chrono>
#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <thread>

#include "phil_rio.hpp"

namespace {
constexpr uint64_t kFpgaBehindUs = 1234500000ull;
double FakeFpga(uint64_t robot_us) { return static_cast<double>(robot_us - kFpgaBehindUs) / 1e6; }
void SleepUntil(uint64_t t) {
    for (uint64_t now = phil_now_us(); now < t; now = phil_now_us())
        std::this_thread::sleep_for(std::chrono::microseconds(t - now));
}
int Die(const char *what, int32_t code) {
    std::fprintf(stderr, "%s: %s (%d): %s\n", what, phil::Client::ErrorName(code), code,
                 phil::Client::LastError().c_str());
    return 1;
}
}  // namespace

int main(int argc, char **argv) {
    if (argc < 2) return 2;
    if (int32_t rc = phil::Client::CheckAbi(); rc != PHIL_OK) return Die("abi", rc);
    phil::Client phil;
    if (int32_t rc = phil.Start(9999, argv[1]); rc != PHIL_OK) return Die("start", rc);

    uint64_t deadline = phil_now_us() + 15000000u;
    while (!phil.LatestPose()) {
        if (phil_now_us() > deadline) return Die("no pose within 15 s", PHIL_ERR_NO_POSE);
        uint64_t now = phil_now_us();
        phil.FeedDifferential(FakeFpga(now), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        SleepUntil(now + 10000);
    }
    if (int32_t rc = phil.SetPose(FakeFpga(phil_now_us()), 1.0, 2.0, 0.0); rc != PHIL_OK)
        return Die("set_pose", rc);
    if (int32_t rc = phil.StartRecording("bindings"); rc != PHIL_OK) return Die("start_recording", rc);
    uint64_t t0 = phil_now_us() + 1000, t_last = 0;
    for (int i = 0; i <= 100; i++) {
        uint64_t t = t0 + static_cast<uint64_t>(i) * 10000u;
        SleepUntil(t);
        double d = i * 0.01;
        if (int32_t rc = phil.FeedDifferential(FakeFpga(t), 0.0, 0.0, d, d, 1.0, 1.0); rc != PHIL_OK)
            return Die("feed", rc);
        t_last = t;
    }
    deadline = phil_now_us() + 3000000u;
    std::optional<phil::Pose> pose;
    for (;;) {
        pose = phil.LatestPose();
        if (pose && std::llabs(static_cast<long long>(pose->t_robot_us) - static_cast<long long>(t_last)) <= 2000)
            break;
        if (phil_now_us() > deadline) return Die("pose of the last sample never came", PHIL_ERR_NO_POSE);
        SleepUntil(phil_now_us() + 2000);
    }
    std::printf("POSE x=%.17g y=%.17g yaw=%.17g std_x=%.17g std_y=%.17g std_yaw=%.17g", pose->x_m, pose->y_m,
                pose->yaw_rad, pose->std_x_m, pose->std_y_m, pose->std_yaw_rad);
    for (int k = 0; k < 9; k++) std::printf(" cov%d=%.17g", k, pose->covariance[k]);
    std::printf(" t_robot_us=%" PRIu64 " t_last_us=%" PRIu64 " t_fpga=%.17g expected_t_fpga=%.17g\n", pose->t_robot_us,
                t_last, pose->timestamp_fpga_s, FakeFpga(t_last));
    if (int32_t rc = phil.StopRecording(); rc != PHIL_OK) return Die("stop_recording", rc);
    return phil.Close() == PHIL_OK ? 0 : 1;
}
