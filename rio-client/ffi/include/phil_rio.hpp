// phil_rio.hpp — header-only C++ wrapper over phil_rio.h (C++17). Link with -lphilrio.
//
//   phil::Client phil;                                   // a member of your Robot class
//   phil.Start(1234);                                    // RobotInit; returns PHIL_OK or an error
//   phil.FeedDifferential(frc::Timer::GetFPGATimestamp().value(), yaw_rad, yaw_rate_rad_s,
//                         left_m, right_m, left_mps, right_mps);   // RobotPeriodic
//   if (auto p = phil.LatestPose()) { /* p->x_m, p->y_m, p->yaw_rad, p->timestamp_fpga_s */ }
//
// Nothing here throws: every call returns the C code (PHIL_OK, PHIL_QUEUE_FULL or PHIL_ERR_*) or
// an empty std::optional, and phil::Client::LastError() says why. The destructor closes and frees.
#ifndef PHIL_RIO_HPP
#define PHIL_RIO_HPP

#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>

#include "phil_rio.h"

namespace phil {

using Pose = phil_pose;
using Status = phil_client_status;

class Client {
  public:
    Client() noexcept : c_(phil_client_new()) {}
    ~Client() { phil_client_free(c_); }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;
    Client(Client &&o) noexcept : c_(std::exchange(o.c_, nullptr)) {}
    Client &operator=(Client &&o) noexcept {
        if (this != &o) {
            phil_client_free(c_);
            c_ = std::exchange(o.c_, nullptr);
        }
        return *this;
    }

    /// Header and library agree on every struct (PHIL_OK), or PHIL_ERR_ABI.
    static int32_t CheckAbi() noexcept { return PHIL_ABI_CHECK(); }

    /// Starts talking to the co-processor of `team` (10.TE.AM.11:5808, or `coproc_addr`,
    /// "HOST[:PORT]").
    int32_t Start(uint32_t team, const char *coproc_addr = nullptr) noexcept {
        phil_config cfg;
        phil_config_init(&cfg, team);
        cfg.coproc_addr = coproc_addr;
        return Start(cfg);
    }
    int32_t Start(const phil_config &cfg) noexcept { return phil_start(c_, &cfg); }
    int32_t Close() noexcept { return phil_close(c_); }

    /// One loop's reads, stamped with the FPGA time they were taken (seconds). NaN yaw or rate:
    /// the gyro does not provide it.
    int32_t FeedDifferential(double fpga_s, double yaw_rad, double yaw_rate_rad_s, double left_m,
                             double right_m, double left_mps, double right_mps) noexcept {
        phil_drive d{};
        d.kind = PHIL_DRIVE_DIFFERENTIAL;
        d.left_m = left_m;
        d.right_m = right_m;
        d.left_mps = left_mps;
        d.right_mps = right_mps;
        phil_imu imu = Gyro(yaw_rad, yaw_rate_rad_s);
        return phil_feed_fpga(c_, fpga_s, imu.valid ? &imu : nullptr, &d);
    }
    int32_t FeedChassisSpeeds(double fpga_s, double yaw_rad, double yaw_rate_rad_s, double vx_mps,
                              double vy_mps, double omega_rad_s) noexcept {
        phil_drive d{};
        d.kind = PHIL_DRIVE_CHASSIS_SPEEDS;
        d.vx_mps = vx_mps;
        d.vy_mps = vy_mps;
        d.omega_rad_s = omega_rad_s;
        phil_imu imu = Gyro(yaw_rad, yaw_rate_rad_s);
        return phil_feed_fpga(c_, fpga_s, imu.valid ? &imu : nullptr, &d);
    }
    /// Any IMU / drive reading (either may be null), FPGA time.
    int32_t Feed(double fpga_s, const phil_imu *imu, const phil_drive *drive) noexcept {
        return phil_feed_fpga(c_, fpga_s, imu, drive);
    }
    /// "The robot is here" (WPILib ResetPosition), FPGA time.
    int32_t SetPose(double fpga_s, double x_m, double y_m, double yaw_rad) noexcept {
        return phil_set_pose_fpga(c_, fpga_s, x_m, y_m, yaw_rad);
    }

    /// The newest fused pose, or empty (no pose yet, not started, closed: see LastError()).
    std::optional<Pose> LatestPose() const noexcept {
        Pose p{};
        if (phil_latest_pose(c_, &p) != PHIL_OK) return std::nullopt;
        return p;
    }
    std::optional<Status> GetStatus() const noexcept {
        Status s{};
        if (phil_status(c_, &s) != PHIL_OK) return std::nullopt;
        return s;
    }

    phil_client *get() const noexcept { return c_; }

    /// This thread's last error message.
    static std::string LastError() {
        std::string s(phil_last_error(nullptr, 0), '\0');
        if (!s.empty()) phil_last_error(&s[0], s.size() + 1);
        return s;
    }
    static const char *ErrorName(int32_t code) noexcept { return phil_error_name(code); }

  private:
    static phil_imu Gyro(double yaw_rad, double yaw_rate_rad_s) noexcept {
        phil_imu imu{};
        if (!std::isnan(yaw_rad)) {
            imu.valid |= PHIL_IMU_YAW;
            imu.yaw_rad = yaw_rad;
        }
        if (!std::isnan(yaw_rate_rad_s)) {
            imu.valid |= PHIL_IMU_RATE;
            imu.rate_rad_s[2] = yaw_rate_rad_s;
        }
        return imu;
    }

    phil_client *c_;
};

}  // namespace phil

#endif  // PHIL_RIO_HPP
